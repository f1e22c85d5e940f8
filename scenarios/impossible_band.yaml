# yaml-language-server: $schema=../schemas/scenario.schema.json
# An impossible request: boosters capped at 0.2 mg/L cannot lift the nodes into [0.25, 0.35].
# The run must finish, report the infeasible steps and nodes, and exit 0 with a warning.
description: u_max too small to reach the band; RFMPC reports infeasibility instead of crashing.
extends: normal_decentralized.yaml
time: {duration: 12h, control_step: 5 min}
evaluation: {start: 6h, end: 12h}
boosters:
  - {node: 2, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
  - {node: 5, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
  - {node: 8, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
  - {node: 10, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
  - {node: 14, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
  - {node: 20, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
  - {node: 25, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
  - {node: 24, type: SETPOINT, u_min: 0.0, u_max: 0.2, initial: 0.2}
