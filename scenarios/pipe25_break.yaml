# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 3.6.3: critical pipe 25 (13 -> 14) feeding booster 14 breaks; 15 and 16 become
# uncontrollable (emergency state of booster 14's zone).
description: Break of critical pipe 25 at 10:00, repaired at 14:00.
extends: normal.yaml
faults:
  - {id: pipe25, type: pipe_break, link: 25, start: "10:00", end: "14:00"}
