# yaml-language-server: $schema=../schemas/scenario.schema.json
# A leak on pipe 14 (5 -> 13), modelled as an emitter at node 13.
description: Leak on pipe 14 (5 -> 13) from 10:00 to 16:00.
extends: normal.yaml
faults:
  - {id: leak14, type: pipe_leak, link: 14, node: 13, coefficient: 0.5, start: "10:00", end: "16:00"}
