# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis benchmark, normal operation: the eight boosters under control, thirteen monitored nodes,
# decentralized RFMPC with the thesis settings (Hp = Hc = 24 h at 5 min, 1 h move blocking,
# safety zone 0.03 mg/L).
description: Benchmark network, all eight boosters controlled, no faults (thesis 6.3).
network: ../inp/thesis_benchmark.inp
time:
  duration: 48h
  control_step: 5 min
band: [0.25, 0.35]
boosters:
  - {node: 2, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 5, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 8, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 10, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 14, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 20, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 25, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 24, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
monitored: [3, 4, 6, 7, 9, 11, 12, 13, 15, 16, 22, 23, 27]
evaluation: {start: 6h, end: 30h}
controller:
  type: rfmpc
  mode: decentralized
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
