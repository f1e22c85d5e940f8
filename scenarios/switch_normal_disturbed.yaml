# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis 5.2 two-zone soft-switching case normal/disturbed: pipe 17 break (zone of 10 disturbed; 5, 14 normal).
description: "DSSRFMPC case normal/disturbed: pipe 17 break (zone of 10 disturbed; 5, 14 normal)."
extends: pipe17_break.yaml
faults:
  - {id: pipe17, type: pipe_break, link: 17, start: "10:00", end: "12:00"}
