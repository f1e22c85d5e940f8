# yaml-language-server: $schema=../schemas/scenario.schema.json
# pipe17_break.yaml with the economic objective: the DSSRFMPC agents minimise the chlorine
# they inject (mass, from each operational state's predicted flows) plus the move penalty,
# the tightened band soft with the same exact penalty, through the break (10:00) and the
# repair (12:00) with the same soft switching.
description: Pipe 17 break 10:00-12:00, DSSRFMPC with the economic objective (least chlorine).
extends: pipe17_break.yaml
controller:
  type: rfmpc
  objective: economic
