# yaml-language-server: $schema=../schemas/scenario.schema.json
# Uncontrolled baseline: the .inp's own sources act as they are.
description: Benchmark, normal operation, no control (the .inp's sources).
extends: normal_base.yaml
controller: {type: none}
