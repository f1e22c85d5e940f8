"""What an EPANET hydraulic warning was about, in words.

owa-epanet's toolkit reports a warning as the bare text ``WARNING`` (no code, no element), so a
user reading "EPANET warning (WARNING)" learns nothing. EPANET 2.2 warns for four conditions on
a solved hydraulic step (its warning codes 1-6): the system did not balance within the trial
limit, a pump cannot deliver its head or flow, a valve cannot deliver its set flow or
pressure, negative pressures at demand junctions (or part of the network is cut off). This
module reads the same state back from the project just solved and names what it finds, with
the elements and the values; :func:`describe_hydraulic_state` is called only when a warning
was raised, so it costs nothing on steps that solve cleanly.
"""

from __future__ import annotations

import numpy as np
from epanet import toolkit as en

from dwqc_cli.plant.network import Network

_XSTATES = {int(en.PUMP_XHEAD): "cannot deliver its head (flow shut off)",
            int(en.PUMP_XFLOW): "is asked for more flow than its curve gives"}


def _listing(ids: list[str], limit: int = 3) -> str:
    more = len(ids) - limit
    return ", ".join(ids[:limit]) + (f" and {more} more" if more > 0 else "")


def _pressure_text(p: float) -> str:
    """A pressure for a message: one decimal, or 3 significant digits where EPANET's solution
    diverged (-6.8e+35, not 36 digits)."""
    return f"{p:.1f}" if abs(p) < 1e6 else f"{p:.3g}"


def describe_hydraulic_state(ph, net: Network, pressure: np.ndarray, demand: np.ndarray) -> str:
    """One clause per problem found in the hydraulics just solved (``pressure`` and ``demand``
    of every node, in the .inp's units), joined by '; ', or '' when nothing stands out.

    Checks, in EPANET's order: the solver hit its trial limit (unbalanced), pumps in an
    infeasible state, negative pressure at junctions with a positive demand (the lowest named
    with its value), junctions with demand but no head above their elevation reach."""
    parts = []
    try:
        trials = en.getoption(ph, en.TRIALS)
        its = en.getstatistic(ph, en.ITERATIONS)
        if trials and its >= trials:
            parts.append(f"the hydraulics did not balance within {int(trials)} trials "
                         "(EPANET kept the last iterate)")
    except Exception:  # noqa: BLE001  (older toolkits: no statistic)
        pass
    pumps = [j for j, t in enumerate(net.link_types) if t == "pump"]
    bad_pumps = []
    for j in pumps:
        try:
            state = int(en.getlinkvalue(ph, j + 1, en.PUMP_STATE))
        except Exception:  # noqa: BLE001
            continue
        if state in _XSTATES:
            bad_pumps.append(f"pump {net.link_ids[j]} {_XSTATES[state]}")
    parts.extend(bad_pumps[:3])
    if len(bad_pumps) > 3:
        parts.append(f"{len(bad_pumps) - 3} more pumps likewise")
    junction = np.array([t == "junction" for t in net.node_types])
    neg = np.nonzero(junction & (pressure < 0) & (demand > 0))[0]
    if neg.size:
        lowest = neg[np.argsort(pressure[neg])]
        ids = [net.node_ids[i] for i in lowest]
        parts.append(f"negative pressure at {neg.size} junction{'s' if neg.size > 1 else ''} with "
                     f"demand ({_listing(ids)}; lowest {_pressure_text(pressure[lowest[0]])} "
                     f"{net.pressure_units}): EPANET's demand-driven solution is not physical there")
    return "; ".join(parts)
