# yaml-language-server: $schema=../schemas/scenario.schema.json
# Model-reality mismatch: demand +/-10 % (redrawn hourly), bulk and wall coefficients +/-20 % per pipe.
description: Benchmark, decentralized RFMPC against a perturbed plant (demand 10 %, bulk/wall 20 %).
extends: normal_decentralized.yaml
uncertainty: {demand: 0.1, demand_period: 1h, bulk: 0.2, wall: 0.2, seed: 1}
