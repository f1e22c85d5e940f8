# yaml-language-server: $schema=../schemas/scenario.schema.json
# Distributed cooperative RFMPC on normal operation (thesis 4.3.2), compared with the
# centralised QP at every step (cooperation.parquet, kpis.json). 2+5+20 feeds the inflow of the
# SETPOINT boosters 10 and 14 (a coupled input constraint), so it also plans them
# (coupled_inputs); agents solve to 1e-5 mg/L so that the cost ratio measures cooperation, not
# OSQP's stopping point (at the default 3e-4 the centralised QP itself is within 1 % of its
# 1e-6 optimum at only ~30 % of steps).
description: Benchmark, normal operation, distributed RFMPC with the centralised comparison.
extends: normal.yaml
controller:
  type: rfmpc
  mode: distributed
  prediction_horizon: 24h
  control_horizon: 24h
  move_blocking: 12
  safety_zone: 0.03
  weights: {tracking: 1.0, du: 1.0}
  agents: region
  solver_tolerance: 1.0e-5
  cooperation: {coupled_inputs: true, tolerance: 1.0e-3, max_iterations: 20, relaxation: 0.5,
                compare_centralized: true}
