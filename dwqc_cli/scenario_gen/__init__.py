"""`dwqc scenario new`: a ready-to-run scenario for any .inp (boosters, monitored nodes, chlorine).

    new_scenario(inp, boosters=10, monitored=20) -> GeneratedScenario (.scenario, .yaml_text)

Steps, all on sparse graph data (nothing dense in the node count):

1. Chlorine set-up when the .inp has none (its quality is not CHEMICAL): first-order bulk decay
   :data:`DEFAULT_BULK_PER_DAY` (1/day) on every pipe and tank, wall decay
   :data:`DEFAULT_WALL_M_PER_DAY` (m/day, converted to ft/day for US units), every reservoir a
   CONCEN source of :data:`DEFAULT_SOURCE_MG_L`, initial quality :data:`DEFAULT_INITIAL_MG_L`
   everywhere (shortens the start-up transient). An .inp with chlorine keeps its own.
2. A pool of candidate monitored nodes: consumer junctions (base demand > 0; all junctions if
   none) spread over the network by farthest-point sampling on hop distance (at most
   ``5 * monitored`` and at least 50 nodes).
3. Boosters: :func:`dwqc_cli.partition.select_boosters` (greedy coverage of the pool in the normal
   state, thesis 3.4.1.1) over at most :data:`MAX_BOOSTER_CANDIDATES` spread junctions plus every
   junction next to a reservoir or tank. SETPOINT boosters, 0..``u_max`` mg/L.
4. Monitored nodes: the pool nodes the chosen boosters control (same thresholds as the
   partition), spread by farthest-point sampling; uncontrolled pool nodes fill up only if too few
   are controlled (the report and the partition then show them as uncontrolled).
5. Band 0.2-0.4 mg/L, duration 24 h, 5 min control step, controller ``rfmpc`` in ``centralized``
   mode (``mode=`` / ``--mode`` picks decentralized or distributed). On networks with more than
   :data:`LARGE_JUNCTIONS` junctions: 10 min control step, 12 h prediction/control horizon and
   ``decentralized`` mode (identification's path kernel and the QPs grow with the number of
   steps; L-Town's whole chain then takes ~75 s and 1.2 GB instead of > 5 min and 6 GB).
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
