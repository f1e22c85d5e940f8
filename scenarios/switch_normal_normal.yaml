# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 5.2 two-zone soft-switching case normal/normal: valve22 stuck part-closed (no zone changes state).
description: "DSSRFMPC case normal/normal: valve22 stuck part-closed (no zone changes state)."
extends: pipe17_break.yaml
faults:
  - {id: valve22, type: valve_fault, link: 22, setting: 200, start: "10:00", end: "14:00"}
