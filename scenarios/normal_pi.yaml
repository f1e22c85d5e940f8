# yaml-language-server: $schema=../schemas/scenario.schema.json
# Baseline for the RFMPC: per-booster PI on the worst node of each booster's zone.
description: Benchmark, normal operation, per-booster PI on each zone's worst node.
extends: normal_base.yaml
controller: {type: pi, kp: 0.5, ki_per_h: 0.5}
