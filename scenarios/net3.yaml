# yaml-language-server: $schema=../schemas/scenario.schema.json
# EPA Example Network 3 (two sources, three tanks) with chlorine added: three SETPOINT boosters
# and twelve monitored nodes, band 0.2-0.4 mg/L. Used by partition and MPC tests on a real network.
description: Net3 with chlorine (bulk -0.5/day, wall -1 ft/day), 3 boosters, 12 monitored nodes.
network: ../inp/Net3.inp
time:
  duration: 24h
  control_step: 5 min
band: [0.2, 0.4]
boosters:
  # chosen with `dwqc partition --select-boosters 5` (greedy coverage: 101, 121, 123, 119, 61);
  # 123 and 61 control no monitored node and are dropped. Unlike 10 / 199 / 171 (next to the
  # sources, inflow ~0.3 mg/L above what the band needs, so a SETPOINT booster there sat
  # inactive for 100-215 steps), these see decayed inflow and stay on their linear piece.
  - {node: 101, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 119, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 121, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 205, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
monitored: [101, 111, 117, 125, 151, 159, 189, 199, 207, 241, 255, 265]
evaluation: {start: 6h, end: 24h}
quality:
  bulk_coeff: -0.5
  wall_coeff: -1.0
  initial: 0.3
  tolerance: 0.001
controller:
  type: constant
