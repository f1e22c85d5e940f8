# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 6.4: pipe 17 (2 -> 10) breaks at 10:00 and is repaired at 12:00. DSSRFMPC: the fault is
# assessed at 10:05 (oracle, one step late), the last agreed trajectories are held, the old and
# new controllers are blended at 10:10 and 10:15 (Ts = 2) and the disturbed-state controller is
# alone from 10:20; the same back to normal after the repair. Booster 8 then serves 9 and 12.
description: Pipe 17 break 10:00-12:00 on the benchmark (disturbed state of booster 10's zone).
extends: normal.yaml
faults:
  - {id: pipe17, type: pipe_break, link: 17, start: "10:00", end: "12:00"}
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
