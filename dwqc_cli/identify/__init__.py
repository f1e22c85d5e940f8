"""Model identification per operational state (experiments, set-membership bounds).

    identify_state(scenario, network, state, faults, Settings()) -> StateResult
    models_for(loaded, network=None, settings=None)             -> {state: StateModel} (cached)
    simulate_with_max(model, u)                                 -> outputs with max(u, inflow)
"""

from dwqc_cli.identify.model import StateModel, Terms

__all__ = ["StateModel", "Terms"]
