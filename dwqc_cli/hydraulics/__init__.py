"""Predicted hydraulics per operational state (thesis 2.3, 3.6): the input of path analysis.

An *operational state* is the network with a fixed set of plant faults held on for the whole
horizon: the fault-free network (``"normal"``), each plant fault of a scenario on its own, and
every set of faults that overlap in time, together. Each state's EPANET hydraulics (no quality)
is run once and cached in memory, keyed by the .inp's sha256, the fault set, the duration and the
control step.

Public API (stable; consumed by partition and identification)::

    operational_states(loaded_or_scenario, network=None, *, duration_s=None)
        -> list[OperationalState]          # normal first, then single faults, then overlaps
    state_hydraulics(network, faults, *, duration_s, control_step_s, scenario=None, name=None)
        -> OperationalState                # one state, cached
    OperationalState: name, active_faults (ids), faults (models), record (HydraulicRecord),
        key, duration_s, control_step_s, quality (scenario Quality or None),
        disconnected (node ids without a path to any reservoir/tank), warnings
"""

from dwqc_cli.hydraulics.states import (OperationalState, clear_cache, operational_states,
                                        state_hydraulics)

__all__ = ["OperationalState", "clear_cache", "operational_states", "state_hydraulics"]
