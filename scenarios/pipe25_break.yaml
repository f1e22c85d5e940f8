# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 3.6.3: critical pipe 25 (13 -> 14) feeding booster 14 breaks; 15 and 16 become
# uncontrollable (emergency state of booster 14's zone).
description: Break of critical pipe 25 at 10:00, repaired at 14:00.
extends: normal.yaml
faults:
  - {id: pipe25, type: pipe_break, link: 25, start: "10:00", end: "14:00"}
# DSSRFMPC as in pipe17_break.yaml: the zone of booster 14 goes to emergency (no booster can
# reach 15 and 16 once pipe 25 is broken) and applies the emergency strategy (thesis: no
# injection); the other zones stay normal. kpis.json / report.html: unserved_nodes.
controller:
  type: rfmpc
  mode: distributed
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
  agents: region
  switching: {mode: soft, steps: 2, hold_steps: 1}
  cooperation: {tolerance: 1.0e-4, max_iterations: 20, relaxation: 0.5}
  fault_detection: {mode: oracle, delay_steps: 1}
  emergency: {strategy: "off"}
