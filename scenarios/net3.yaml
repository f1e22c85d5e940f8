# yaml-language-server: $schema=../schemas/scenario.schema.json
# EPA Example Network 3 (two sources, three tanks) with chlorine added: four SETPOINT boosters
# and ten monitored nodes, band 0.2-0.4 mg/L. Used by partition and MPC tests on a real network.
description: Net3 with chlorine (bulk -0.5/day, wall -1 ft/day), 4 boosters, 10 monitored nodes.
network: ../inp/Net3.inp
time:
  duration: 24h
  control_step: 5 min
band: [0.2, 0.4]
boosters:
  - {node: 10, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 199, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 121, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 171, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
monitored: [101, 111, 117, 125, 151, 159, 189, 199, 207, 241, 255, 265]
evaluation: {start: 6h, end: 24h}
quality:
  bulk_coeff: -0.5
  wall_coeff: -1.0
  initial: 0.3
  tolerance: 0.001
controller:
  type: constant
