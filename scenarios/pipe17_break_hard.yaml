# yaml-language-server: $schema=../schemas/scenario.schema.json
# Twin of pipe17_break.yaml with hard switching (omega = 1 right after the hold step), for the
# soft-vs-hard comparison (benchmarks/bench_dssrfmpc.py).
description: Pipe 17 break 10:00-12:00, DSSRFMPC with hard switching.
extends: pipe17_break.yaml
controller:
  type: rfmpc
  switching: {mode: hard, steps: 2, hold_steps: 1}
