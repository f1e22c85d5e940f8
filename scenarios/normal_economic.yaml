# yaml-language-server: $schema=../schemas/scenario.schema.json
# normal.yaml with the economic objective: the decentralized RFMPC minimises the chlorine it
# injects (mass, from the predicted flows through the boosters) plus the move penalty, keeping
# the band tightened by the safety zone as soft constraints with the same exact penalty. The
# residuals then sit near the tightened band's lower edge (0.28 mg/L) instead of its middle.
description: Benchmark network, no faults, RFMPC with the economic objective (least chlorine).
extends: normal.yaml
controller:
  type: rfmpc
  objective: economic
