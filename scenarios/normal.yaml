# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis benchmark, normal operation: the eight boosters under control, thirteen monitored nodes,
# decentralized RFMPC with the thesis settings (Hp = Hc = 24 h at 5 min, 1 h move blocking,
# safety zone 0.03 mg/L). The plant is normal_base.yaml.
description: Benchmark network, all eight boosters controlled, no faults (thesis 6.3).
extends: normal_base.yaml
controller:
  type: rfmpc
  mode: decentralized
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
