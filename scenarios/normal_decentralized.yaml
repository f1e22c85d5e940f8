# yaml-language-server: $schema=../schemas/scenario.schema.json
# RFMPC, one independent controller per region of boosters sharing controlled nodes (no exchange).
description: Benchmark, normal operation, decentralized RFMPC (thesis settings, 1 h move blocking).
extends: normal.yaml
controller:
  type: rfmpc
  mode: decentralized
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
