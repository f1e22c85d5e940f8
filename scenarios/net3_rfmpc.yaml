# yaml-language-server: $schema=../schemas/scenario.schema.json
# Net3 (not the benchmark) under decentralized RFMPC with the thesis settings (Hp = Hc = 24 h at
# 5 min, 1 h move blocking, safety zone 0.03 mg/L); boosters, bounds and monitored nodes as in
# net3.yaml (see there why they sit where they do). Checked by tests/test_rfmpc_net3.py.
description: Net3 with chlorine, 7 SETPOINT boosters, decentralized RFMPC (24 h horizon, 1 h blocking).
extends: net3.yaml
controller:
  type: rfmpc
  mode: decentralized
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
