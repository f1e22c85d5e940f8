# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 5.2 two-zone soft-switching case disturbed/emergency: pipe 17 (zone of 10 disturbed)
# and pipe 25 (zone of 14 emergency) overlap 10:30-12:00 (combined state pipe17+pipe25).
description: "DSSRFMPC case disturbed/emergency: pipe 17 and pipe 25 breaks overlapping."
extends: pipe17_break.yaml
faults:
  - {id: pipe17, type: pipe_break, link: 17, start: "10:00", end: "12:00"}
  - {id: pipe25, type: pipe_break, link: 25, start: "10:30", end: "14:00"}
