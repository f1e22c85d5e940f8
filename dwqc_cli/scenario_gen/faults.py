"""The pipe whose break a generated scenario is ready for: the partition's first critical pipe
(a bridge whose loss leaves boosters or their zones without a path to any reservoir or
tank), or, where there is none, the main leaving the booster that carries the most water.
Written into the scenario as a commented fault with times in the evaluation window, for the
user to switch on."""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.units import clock_hm

BREAK_S = 4 * 3600.0       # the template's break: 4 h, starting mid-window


def break_candidate(scenario, network, zones: dict[str, list[str]]) -> tuple[str, str] | None:
    """(link id, why) of the pipe to break, or None when the network has no pipe next to a
    booster.

    Parameters
    ----------
    scenario : Scenario
        Its boosters and fault-free hydraulics (demand model) are used.
    network : Network
    zones : dict
        Booster id -> the monitored nodes it holds (the critical-pipe test's zones).
    """
    from dwqc_cli.hydraulics import operational_states
    from dwqc_cli.partition.zones import critical_links

    boosters = scenario.booster_ids
    crit = critical_links(network, boosters, zones)
    if crit:
        c = crit[0]
        return c["link"], (f"critical pipe (`dwqc partition`): its loss leaves booster(s) "
                           f"{', '.join(c['boosters'])}, or the nodes they hold, without a "
                           f"path to any reservoir or tank")
    st = operational_states(scenario, network)[0]
    if not st.ok:
        return None
    q = np.abs(np.asarray(st.record.flow)).mean(axis=0)         # (L,) mean |flow|
    best = None
    for b in boosters:
        i = network.node_index(b)
        for j in np.flatnonzero((network.link_nodes == i).any(axis=1)):
            if network.link_types[j] == "pipe" and (best is None or q[j] > best[0]):
                best = (float(q[j]), j, b)
    if best is None:
        return None
    return network.link_ids[best[1]], (f"no critical pipe: the main next to booster "
                                       f"{best[2]}, the booster pipe carrying the most water")


def fault_comment(link: str, why: str, window: tuple[float, float]) -> list[str]:
    """YAML comment lines: a 4 h break of ``link`` starting mid-``window`` (s), to uncomment."""
    from dwqc_cli.planning.faults import FAULT_EVERY_S
    w0, w1 = window
    start = float(np.floor(((w0 + w1) / 2) / 3600.0) * 3600.0)
    end = min(start + BREAK_S, w1)
    return [f"# Fault tolerance: to study a break of pipe {link} ({why}), uncomment:",
            "# faults:",
            f"#   - {{id: break_{link}, type: pipe_break, link: '{link}', start: "
            f"'{clock_hm(start)}', end: '{clock_hm(end)}'}}",
            "#   (the controller's fault detection is residual: the broken pipe reads no flow "
            "while its ends' heads part, and its repair the pipe flowing or its ends meeting;",
            "#   a booster the break cuts off holds its value (emergency: strategy hold): no "
            "water passes it, and the first water after the repair is dosed;",
            "#   the plan made before the run is then also judged with the break starting "
            f"every {FAULT_EVERY_S / 3600:g} h of the window, whatever its start here, and may "
            "dose more to survive it;",
            "#   change name: as well, or the run with the break replaces the fault-free one in "
            "runs/<name>)"]
