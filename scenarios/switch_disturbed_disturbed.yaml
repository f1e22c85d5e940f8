# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 5.2 two-zone soft-switching case disturbed/disturbed: pipe 30 break (zones of 5 and 20 disturbed).
description: "DSSRFMPC case disturbed/disturbed: pipe 30 break (zones of 5 and 20 disturbed)."
extends: pipe17_break.yaml
faults:
  - {id: pipe30, type: pipe_break, link: 30, start: "10:00", end: "13:00"}
