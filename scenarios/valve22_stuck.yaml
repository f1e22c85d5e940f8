# yaml-language-server: $schema=../schemas/scenario.schema.json
# The isolation valve on pipe 22 (9 -> 8) sticks part-closed (minor-loss coefficient 200).
description: Valve on pipe 22 stuck part-closed from 10:00 to 14:00.
extends: normal.yaml
faults:
  - {id: valve22, type: valve_fault, link: 22, setting: 200, start: "10:00", end: "14:00"}
