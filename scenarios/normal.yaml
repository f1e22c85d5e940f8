# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis benchmark, normal operation: the eight boosters under control, thirteen monitored nodes,
# decentralized RFMPC with the thesis settings (Hp = Hc = 24 h at 5 min, 5 min moves for 30 min then 2 h blocks,
# safety zone 0.03 mg/L). The plant is normal_base.yaml.
description: Benchmark network, all eight boosters controlled, no faults (thesis 6.3).
extends: normal_base.yaml
controller:
  type: rfmpc
  mode: decentralized
  prediction_horizon: 24h
  control_horizon: 24h
  # the first 30 min of the plan move every step (as the thesis's unblocked Hc), then 2 h moves:
  # tightened band 0.935 (hourly moves throughout) -> 0.962, a smaller QP (18 moves per booster)
  move_blocking: 24
  head_blocking: 1
  head_span: 30min
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
