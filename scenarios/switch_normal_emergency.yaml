# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 5.2 two-zone soft-switching case normal/emergency: pipe 25 break (zone of 14 emergency; others normal).
description: "DSSRFMPC case normal/emergency: pipe 25 break (zone of 14 emergency; others normal)."
extends: pipe17_break.yaml
faults:
  - {id: pipe25, type: pipe_break, link: 25, start: "10:00", end: "14:00"}
