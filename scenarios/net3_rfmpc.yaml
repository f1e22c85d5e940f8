# yaml-language-server: $schema=../schemas/scenario.schema.json
# Net3 (not the benchmark) under decentralized RFMPC with the thesis settings (Hp = Hc = 24 h at
# 5 min, 5 min moves for 30 min then 1 h blocking, safety zone 0.03 mg/L); boosters, bounds and monitored nodes as in
# net3.yaml (see there why they sit where they do). Checked by tests/test_rfmpc_net3.py.
description: Net3 with chlorine, 7 SETPOINT boosters, decentralized RFMPC (24 h horizon, 5 min moves for 30 min, then 1 h).
extends: net3.yaml
controller:
  type: rfmpc
  mode: decentralized
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  head_blocking: 1
  head_span: 30min
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
