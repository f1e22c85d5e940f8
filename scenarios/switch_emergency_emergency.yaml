# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 5.2 two-zone soft-switching case emergency/emergency: pipe 25 (cuts booster 14 off 15 and
# 16) and pipes 17 and 22 (cut booster 10's area 9-12 off every source) break together.
description: "DSSRFMPC case emergency/emergency: pipe 25 with pipes 17 and 22."
extends: pipe17_break.yaml
faults:
  - {id: pipe25, type: pipe_break, link: 25, start: "10:00", end: "14:00"}
  - {id: pipe17, type: pipe_break, link: 17, start: "10:00", end: "14:00"}
  - {id: pipe22, type: pipe_break, link: 22, start: "10:00", end: "14:00"}
