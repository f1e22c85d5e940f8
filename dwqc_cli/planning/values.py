"""Each booster's anchor value: what it applies at t = 0 and what every controller, baseline
and plan starts from when nothing else is known."""

from __future__ import annotations

import numpy as np


def initial_values(scenario, network) -> np.ndarray:
    """Each booster's value at t = 0.

    Parameters
    ----------
    scenario : Scenario
    network : Network
        The .inp read (its ``sources``).

    Returns
    -------
    (B,) float array, scenario booster order, mg/L (MASS boosters mg/min): ``initial`` where
    the scenario gives one, else the .inp's source strength clipped to the bounds, else
    ``u_min``.
    """
    out = []
    for b in scenario.boosters:
        if b.initial is not None:
            out.append(b.initial)
        elif b.node in network.sources:
            out.append(min(max(network.sources[b.node][1], b.u_min), b.u_max))
        else:
            out.append(b.u_min)
    return np.array(out, dtype=float)
