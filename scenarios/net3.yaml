# yaml-language-server: $schema=../schemas/scenario.schema.json
# EPA Example Network 3 (two sources, three tanks) with chlorine added: seven SETPOINT boosters
# and twelve monitored nodes, band 0.2-0.4 mg/L. Used by partition and MPC tests on a real network.
description: Net3 with chlorine (bulk -0.5/day, wall -1 ft/day), 7 boosters, 12 monitored nodes.
network: ../inp/Net3.inp
time:
  duration: 24h
  control_step: 5 min
band: [0.2, 0.4]
boosters:
  # Placed so that every monitored node has a booster that actually reaches it when it is fed
  # (single-booster gains from `dwqc partition --select-boosters` / step_gains, window 6-24 h).
  # The earlier set 101 / 119 / 121 / 205 left three nodes physically out of reach for part of
  # the day, so no controller could hold them (constant 0.3 everywhere: 125 0.56, 151 0.47,
  # 241 0.69, 255 0.00 in band):
  #  - 125 is fed from 121 until ~12 h and 22-24 h, but from tank 3 (via 20 -> 127) 12-22 h,
  #    when 121's gain to it is 0.09: booster 127 (tank 3 side, gain 0.8-0.94) covers that part;
  #  - 151 sits between three long 8-12" pipes (from 119, 149, 153) with low velocity: every
  #    upstream booster sees it with gain < 0.75 and <= 0.2 at times, so a booster at 153
  #    (controls 151 only, gain 0.2-0.77) doses it at up to 0.6 mg/L;
  #  - 241 / 255: 205 has to over-dose 207 (gain 0.7-0.96) to lift 255 (gain 0.03-0.47), so 239
  #    (next to 241, gain ~1; 255 gain 0.07-0.88) takes them; from 23 h on 255 drinks tank 2,
  #    so 50 (tank 2 outlet) doses the tank's water. 50 controls no node by the partition's
  #    rule (it reaches 255 < 50% of the window) and RFMPC holds it at its initial value.
  # 119 is dropped (121 upstream of it reaches 151 / 159 / 199 / 207 / 265 on its own).
  # Bounds 0.1-0.5 mg/L (153: 0.1-0.7, it doses 151 through gains of 0.2-0.77). They were held
  # inside the band (0.2-0.4) as a workaround while the identified model mispredicted: the
  # path kernel's delays are a sample off EPANET's on Net3, the unwidened terms carried only
  # 0.5-0.7 of the gain and the free response the rest at the experiments' mean level, so over
  # the 24 h horizon the prediction was off by up to 0.07 mg/L at 0.3 mg/L (0.15 on a ladder)
  # and the RFMPC over-dosed with 0-1 mg/L (0.90 overall in band). With per-node widened
  # delays (identify Settings.widen_select; tests/test_net3_prediction.py) net3_rfmpc holds
  # 1.000 at every node with 0.1-0.5 (the old model: 0.994, 207 0.935), 0.999 with 0.1-0.6
  # (241 0.991) and 0.993 with 0-1 (125 0.94, 241 0.98): the identification ladder levels
  # saturate at u_max - 0.075, so the wider the bounds the further the excitation runs above
  # the ~0.3 mg/L operating point (0.93-1.0 mg/L with 0-1).
  - {node: 101, type: SETPOINT, u_min: 0.1, u_max: 0.5, initial: 0.3}
  - {node: 121, type: SETPOINT, u_min: 0.1, u_max: 0.5, initial: 0.3}
  - {node: 205, type: SETPOINT, u_min: 0.1, u_max: 0.5, initial: 0.3}
  - {node: 127, type: SETPOINT, u_min: 0.1, u_max: 0.5, initial: 0.3}
  - {node: 239, type: SETPOINT, u_min: 0.1, u_max: 0.5, initial: 0.3}
  - {node: 50, type: SETPOINT, u_min: 0.1, u_max: 0.5, initial: 0.3}
  - {node: 153, type: SETPOINT, u_min: 0.1, u_max: 0.7, initial: 0.45}
monitored: [101, 111, 117, 125, 151, 159, 189, 199, 207, 241, 255, 265]
evaluation: {start: 6h, end: 24h}
quality:
  bulk_coeff: -0.5
  wall_coeff: -1.0
  initial: 0.3
  tolerance: 0.001
controller:
  type: constant
