# yaml-language-server: $schema=../schemas/scenario.schema.json
# A scenario of your own on top of a shipped one: the pipe-17 break with a narrower safety
# zone (0.02 mg/L each side instead of 0.03). Mappings merge into the base, lists replace it.
#   dwqc simulate --scenario examples/pipe17_safety_zone.yaml --out runs/pipe17_sz002
description: Pipe 17 break 10:00-12:00, DSSRFMPC with a 0.02 mg/L safety zone.
extends: ../scenarios/pipe17_break.yaml
controller: {safety_zone: 0.02}
