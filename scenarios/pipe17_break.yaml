# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 6.4: pipe 17 (2 -> 10) breaks at 10:00 and is repaired at 12:00.
description: Pipe 17 break 10:00-12:00 on the benchmark (disturbed state of booster 10's zone).
extends: normal.yaml
faults:
  - {id: pipe17, type: pipe_break, link: 17, start: "10:00", end: "12:00"}
