# yaml-language-server: $schema=../schemas/scenario.schema.json
# Thesis benchmark plant, normal operation: eight boosters, thirteen monitored nodes, boosters
# held at their initial values. Base of normal.yaml (RFMPC) and of the baselines (normal_pi,
# normal_none), whose controller sections would otherwise merge with the RFMPC settings.
description: Benchmark network, no faults, boosters constant (plant of the normal scenarios).
network: ../inp/thesis_benchmark.inp
time:
  duration: 48h
  control_step: 5 min
band: [0.25, 0.35]
boosters:
  - {node: 2, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 5, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 8, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 10, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 14, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 20, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 25, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
  - {node: 24, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}
monitored: [3, 4, 6, 7, 9, 11, 12, 13, 15, 16, 22, 23, 27]
evaluation: {start: 6h, end: 30h}
# The .inp's quality tolerance (0.01 mg/L) is a tenth of the band: EPANET merges water that
# differs by less into one segment, which a linear model cannot follow. The estimation
# experiments run at 0.001 mg/L (the plant and the validation run keep the .inp's 0.01):
# validation max error 0.015 -> 0.011 mg/L (docs/identification.md).
identification: {experiment_tolerance_mg_L: 0.001}
controller:
  type: constant
