# yaml-language-server: $schema=../schemas/scenario.schema.json
# EPA Example Network 1 (its own chlorine set-up): two SETPOINT boosters, eight monitored nodes.
description: Net1, boosters at 10 and 22, all other junctions monitored.
network: ../inp/Net1.inp
time:
  duration: 24h
  control_step: 5 min
band: [0.2, 0.4]
boosters:
  - {node: 10, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.5}
  - {node: 22, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
monitored: [11, 12, 13, 21, 23, 31, 32, 2]
evaluation: {start: 6h, end: 24h}
controller:
  type: constant
