# yaml-language-server: $schema=../schemas/scenario.schema.json
# The chlorine sensor at node 11 reads 0.05 mg/L high from 10:00 to 16:00 (measurement only).
description: Chlorine sensor bias at node 11, 10:00-16:00.
extends: normal.yaml
faults:
  - {id: sensor11, type: sensor_fault, node: 11, variable: chlorine, kind: bias, magnitude: 0.05, start: "10:00", end: "16:00"}
