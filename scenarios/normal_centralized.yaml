# yaml-language-server: $schema=../schemas/scenario.schema.json
# RFMPC, one QP over all eight boosters and every controlled node (comparison for distributed).
description: Benchmark, normal operation, centralized RFMPC (thesis settings, 1 h move blocking).
extends: normal.yaml
controller:
  type: rfmpc
  mode: centralized
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
