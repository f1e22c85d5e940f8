# yaml-language-server: $schema=../schemas/scenario.schema.json
# pipe17_break.yaml with the residual fault detector (measured link flows against the predicted
# hydraulics of each known operational state) instead of the oracle.
description: Pipe 17 break 10:00-12:00, DSSRFMPC, residual fault detection.
extends: pipe17_break.yaml
controller:
  type: rfmpc
  fault_detection: {mode: residual, threshold: 0.05}
