# yaml-language-server: $schema=../schemas/scenario.schema.json
# Pump 201 (reservoir 200 -> 201) fails at 10:00 and is repaired at 13:00.
description: Pump 201 failure 10:00-13:00.
extends: normal.yaml
faults:
  - {id: pump201, type: pump_failure, link: 201, start: "10:00", end: "13:00"}
