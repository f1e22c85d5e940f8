# yaml-language-server: $schema=../schemas/scenario.schema.json
# The clairvoyant yardstick on the normal plant: the best open-loop schedule for this very plant,
# knowing its future exactly, computed from EPANET's responses of the plant (1 + 8 boosters x
# 48 hourly moves runs) and two LPs (least band violation, then least chlorine). SETPOINT
# boosters are kept active by bounds learned from replays (dwqc_cli/control/clairvoyant.py).
description: Clairvoyant open-loop schedule on the benchmark, no faults (the yardstick).
extends: normal_base.yaml
controller:
  type: clairvoyant
  move_every: 1h
  margin: 0.01
