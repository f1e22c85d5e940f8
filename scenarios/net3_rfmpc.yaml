# yaml-language-server: $schema=../schemas/scenario.schema.json
# Net3 (not the benchmark) under decentralized RFMPC with the thesis settings.
description: Net3 with chlorine, 3 SETPOINT boosters, decentralized RFMPC (24 h horizon, 1 h blocking).
extends: net3.yaml
controller:
  type: rfmpc
  mode: decentralized
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
