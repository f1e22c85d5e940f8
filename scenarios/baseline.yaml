# yaml-language-server: $schema=../schemas/scenario.schema.json
# The thesis benchmark as published: the .inp's own fixed SETPOINT sources, no control.
description: Uncontrolled baseline (the .inp's sources), benchmark network, 48 h.
network: ../inp/thesis_benchmark.inp
time:
  duration: 48h
  control_step: 5 min
boosters: [2, 5, 8, 10, 14, 20, 25, 24]
monitored: [3, 4, 6, 7, 9, 11, 12, 13, 15, 16, 22, 23, 27]
band: [0.25, 0.35]
evaluation: {start: 6h, end: 30h}
controller: {type: none}
