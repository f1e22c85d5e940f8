"""Flow-path analysis and partitioning (thesis 3.3, 3.4, 3.6, 6.2.3): who controls what.

Public API (stable names; identification and MPC build on them)::

    from dwqc_cli.hydraulics import operational_states, OperationalState
    from dwqc_cli.partition import path_kernel, PathKernel, KernelTerms, partition, ...

    path_kernel(network, state, boosters, targets, control_step_s=None, n_steps=None, *,
                tau_s=None, booster_types=None, quality=None, prune=1e-6) -> PathKernel
        Sparse time-varying kernel: PathKernel.terms (KernelTerms COO arrays b, row, k, d, coef)
        means  y_target[row](k + d) += coef * u_booster[b](k),  d >= 1 control steps,
        u_b(k) applied over [k dt, (k+1) dt). PathKernel.inflow: same for each booster node's
        mixed inflow (rows = boosters), the SETPOINT activity constraint.
        Helpers: pair(b, n), gain(b, n), gain_matrix(), impact(b, n), delay_set(b, n) ->
        (n_min, n_max).
    reach(network, state, boosters, targets, control_step_s=None, n_steps=None, *,
          tau_s=None, booster_types=None, quality=None, min_coef=1e-3) -> Reach
        The cheap route for controllability: per-booster gains (= the kernel's gains summed
        over injection steps) and latest/earliest significant arrivals (delay ranges), with a
        ring-buffer history; gain_matrix(), delays(), delay_set(b, n).
    partition(loaded_scenario, network=None, *, thresholds=Thresholds(), states=None,
              method="auto")    # "reach" (default), or "kernel" (also when keep_kernels)
        -> PartitionResult (per state: controls, delay/impact ranges, zones, regions,
           uncontrolled, critical pipes, zone_state normal/disturbed/emergency)
    node_to_node(network, state, control_step_s, ...) -> NodeToNode (thesis 3.4.1.2)
    select_boosters(network, state, monitored, k, candidates=None) -> list[str]
    pipe_transit(network, state, link, tau_s) -> (times_s, transit_s)
"""

from dwqc_cli.partition.core import (NodeToNode, PartitionResult, node_to_node, partition,
                                     pipe_transit, select_boosters)
from dwqc_cli.partition.gains import step_gains
from dwqc_cli.partition.kernel import KernelTerms, PathKernel, path_kernel
from dwqc_cli.partition.reach import Reach, reach
from dwqc_cli.partition.tracking import booster_specs, masking_nodes
from dwqc_cli.partition.transport import Transport, decay_rates, link_transport
from dwqc_cli.partition.zones import StatePartition, Thresholds

# networkx is imported by the functions that build graphs, not here: reading a cached
# partition (every warm run) needs no graph library

__all__ = ["KernelTerms", "NodeToNode", "PartitionResult", "PathKernel", "Reach", "StatePartition",
           "Thresholds", "Transport", "booster_specs", "decay_rates", "link_transport",
           "masking_nodes", "node_to_node", "partition", "path_kernel", "pipe_transit", "reach",
           "select_boosters", "step_gains"]
