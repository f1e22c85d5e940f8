"""`dwqc scenario new`: a ready-to-run scenario for any .inp (boosters, monitored nodes, chlorine).

    new_scenario(inp, boosters=10, monitored=20) -> GeneratedScenario (.scenario, .yaml_text,
                                                    .warnings, .not_held, .constant_values)
    best_constant_values(scenario, network)     -> BestConstant (the constant baseline)

Every decision and its reason is written into the YAML as a comment. Steps:

1. Control step 5 min (10 min above :data:`LARGE_JUNCTIONS` junctions).
2. Chlorine (:mod:`.chlorine`): the .inp's when it is real and within the band; a
   declared-but-empty section (zero decay, zero initial quality, no source) counts as none and
   gets documented defaults; sources above the band's high are overridden to the band centre,
   with a warning that gives the numbers (SETPOINT boosters only add chlorine).
3. A pool of candidate monitored nodes (consumer junctions spread by farthest-point sampling).
4. Boosters: greedy coverage of the pool (:func:`dwqc_cli.partition.select_boosters`); when
   coverage saturates, the rest only where they hold pool nodes (none that controls nothing).
5. Monitored nodes the boosters can hold: best booster's mean gain >= ``HOLD_MIN_GAIN``, its
   water there >= half of the window, arriving within ``HOLD_MAX_DELAY_S``, and the gains of
   one booster's nodes within (low + 0.02) / (high - 0.02) of each other (one setting must
   put all of them in band). Others fill up only if too few are held, reported with the reason.
6. Horizon from the latest booster-to-node arrival (1.25 x + 1 h, 3-24 h; 12 h cap on large
   networks), blocking with a fine head (every step for 30 min, then ~12 moves), evaluation
   after a measured warm-up (that arrival), mode decentralized where the partition's regions
   separate.
7. Bounds from the gains (1.25 x the level that lifts the weakest held node to the high), the
   boosters start at the best constant dosing (:mod:`.baseline`, EPANET runs), u_max at most
   max(1.25 x, + 0.1 mg/L) that constant (the regime identification excites), RFMPC
   ``weights.u`` 10 anchoring the boosters at the feedforward plan (``feedforward:
   plant_schedule``: the best joint schedule shown on the nominal plant, or that constant).
"""

from dwqc_cli.scenario_gen.baseline import BestConstant, best_constant_values, constant_run
from dwqc_cli.scenario_gen.chlorine import (DEFAULT_BULK_PER_DAY, DEFAULT_WALL_M_PER_DAY,
                                            chlorine_setup, has_real_chlorine)
from dwqc_cli.scenario_gen.generator import (DEFAULT_INITIAL_MG_L, DEFAULT_SOURCE_MG_L,
                                             LARGE_CONTROL_STEP_S, LARGE_HORIZON_S, LARGE_JUNCTIONS,
                                             MAX_BOOSTER_CANDIDATES, GeneratedScenario,
                                             farthest_points, new_scenario)

__all__ = ["BestConstant", "best_constant_values", "chlorine_setup", "constant_run",
           "has_real_chlorine", "DEFAULT_BULK_PER_DAY", "DEFAULT_INITIAL_MG_L", "DEFAULT_SOURCE_MG_L",
           "DEFAULT_WALL_M_PER_DAY", "LARGE_CONTROL_STEP_S", "LARGE_HORIZON_S",
           "LARGE_JUNCTIONS", "MAX_BOOSTER_CANDIDATES", "GeneratedScenario",
           "farthest_points", "new_scenario"]
