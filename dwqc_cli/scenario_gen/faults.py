"""The pipe whose break a generated scenario is ready for, written into the scenario as a
commented fault with times in the evaluation window, for the user to switch on.

The candidates: the partition's critical pipes (bridges whose loss leaves boosters or their
zones without a path to any reservoir or tank), those cutting off the fewest nodes first,
then the pipes next to a booster, the one carrying the most water first. Each is tried as
the fault-state identification will run it (EPANET's hydraulics with the pipe closed for the
whole run) until one is usable: EPANET balances with it (else uncommenting it stops the
run), its hydraulics do not diverge nor add negative pressures (under demand-driven
analysis the nodes a bridge cuts off keep their demands), and the pipe carries water during
the break in the fault-free run (else the break changes nothing and no detector can see it).
Where none of the first :data:`MAX_TRIED` is usable on every count, the least bad one is
written with what is wrong with it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dwqc_cli.config.units import clock_hm

BREAK_S = 4 * 3600.0       # the template's break: 4 h, starting mid-window
MAX_TRIED = 6              # candidate pipes tried (one EPANET hydraulic run each)


@dataclass(frozen=True)
class BreakTemplate:
    """The pipe a generated scenario's commented break closes, and why."""

    link: str
    why: str                       # how it was chosen (critical pipe, or main at a booster)
    start_s: float
    end_s: float
    caveats: tuple[str, ...] = ()  # what is wrong with it where no candidate is clean
    needs_pda: bool = False        # its hydraulics are physical only with PDA demands
    fails: bool = False            # EPANET cannot run the network with it (nor any tried)
    tried: int = 1                 # candidates tried


def break_times(window: tuple[float, float]) -> tuple[float, float]:
    """(start, end) s of the template's break in the evaluation ``window`` (s): 4 h (at most
    half the window) from the window's middle hour, moved earlier where the repair would
    otherwise come less than an hour (a quarter of the window) before its end."""
    w0, w1 = window
    dur = min(BREAK_S, (w1 - w0) / 2)
    after = min(3600.0, (w1 - w0) / 4)
    start = min(np.floor((w0 + w1) / 2 / 3600.0) * 3600.0, w1 - dur - after)
    # whole 10 min where the window allows, whole minutes at least (the YAML's HH:MM)
    start = max(np.ceil(w0 / 60.0) * 60.0, np.floor(start / 600.0) * 600.0)
    return float(start), float(start + dur)


def _candidates(scenario, network, zones: dict[str, list[str]]) -> list[tuple[str, str]]:
    """(link id, why) in the order they are tried (the module docstring)."""
    from dwqc_cli.hydraulics import operational_states
    from dwqc_cli.partition.zones import critical_links

    out = []
    crit = [c for c in critical_links(network, scenario.booster_ids, zones)
            if network.link_types[network.link_index(c["link"])] == "pipe"]   # (not a pump)
    for c in sorted(crit, key=lambda c: len(c["nodes_cut_off"])):
        out.append((c["link"], f"critical pipe (`dwqc partition`): its loss leaves booster(s) "
                               f"{', '.join(c['boosters'])}, or the nodes they hold, without "
                               f"a path to any reservoir or tank"))
    st = operational_states(scenario, network)[0]
    if st.ok:
        q = np.abs(np.asarray(st.record.flow)).mean(axis=0)         # (L,) mean |flow|
        mains = []
        for b in scenario.booster_ids:
            i = network.node_index(b)
            for j in np.flatnonzero((network.link_nodes == i).any(axis=1)):
                if network.link_types[j] == "pipe":
                    mains.append((-float(q[j]), network.link_ids[j], b))
        seen, crit = {x[0] for x in out}, bool(out)
        for r, (_, lid, b) in enumerate(sorted(mains)):
            if lid not in seen:
                seen.add(lid)
                out.append((lid, ("" if crit else "no critical pipe: ")
                            + f"the main next to booster {b}"
                            + (", the booster pipe carrying the most water" if r == 0 else "")))
    return out


def _judge(scenario, network, link: str, times: tuple[float, float], normal, base: dict
           ) -> tuple:
    """(rank, caveats, needs_pda) of breaking ``link``: rank (fails, diverges, adds negative
    pressures, idle) with 0 for each count it passes. ``base``: the fault-free run's
    :func:`pressure_check`."""
    from dwqc_cli.config.checks import resolved_duration
    from dwqc_cli.config.faults import PipeBreak
    from dwqc_cli.control.supervisor import FLOW_FLOOR
    from dwqc_cli.hydraulics.physical import DIVERGED, pressure_check
    from dwqc_cli.hydraulics.states import state_hydraulics

    dm = scenario.hydraulics.demand_model
    fault = [PipeBreak(id="template", type="pipe_break", link=link, start=0.0)]

    def check(sc):
        st = state_hydraulics(network, fault, duration_s=resolved_duration(sc, network),
                              control_step_s=float(sc.time.control_step), scenario=sc)
        if st.record is None:
            return None, st.error
        if float(st.record.times[-1]) < float(normal.record.times[-1]) - float(
                sc.time.control_step):
            return None, (f"EPANET stops the hydraulics at "
                          f"{float(st.record.times[-1]) / 3600:g} h")
        got = pressure_check(st.record.pressure, network, sc.hydraulics.demand_model,
                             st.record.flow, cut_off=st.isolated)
        return got, None

    got, err = check(scenario)
    if got is None:
        return (1, 1, 1, 1), (f"EPANET cannot balance the network with this pipe closed "
                              f"from the start, as the break's own model is identified ({err}):"
                              f" uncommenting it stops the run",), False
    diverged = int(got["min_pressure"] < -DIVERGED)
    extra = int(got["negative_pressure_junctions"] > base["negative_pressure_junctions"])
    j = network.link_index(link)
    dt = float(scenario.time.control_step)
    steps = np.arange(times[0], times[1], dt)
    flow = np.array([abs(float(normal.record.flow[normal.record.at(t), j])) for t in steps])
    # idle as the residual detector reads flows: against the link's mean |flow|, floored at
    # FLOW_FLOOR of the median link's, within the detection threshold
    mean = np.abs(np.asarray(normal.record.flow)).mean(axis=0)
    scale = max(float(mean[j]), FLOW_FLOOR * float(np.median(mean)), 1e-9)
    det = getattr(scenario.controller, "fault_detection", None)
    idle = int(flow.size == 0 or float(flow.max()) <= (det.threshold if det else 0.05) * scale)
    caveats, pda = [], False
    if diverged or extra:
        if dm == "DDA":
            p_sc = scenario.model_copy(update={"hydraulics": scenario.hydraulics.model_copy(
                update={"demand_model": "PDA"})})
            with_pda, _ = check(p_sc)
            pda = with_pda is not None and with_pda["min_pressure"] > -DIVERGED and (
                with_pda["negative_pressure_junctions"] <= base["negative_pressure_junctions"])
        what = (f"EPANET's hydraulic solution diverges (pressures down to "
                f"{got['min_pressure']:.3g} {got['pressure_unit']})" if diverged else
                f"EPANET gives negative pressure at {got['negative_pressure_junctions']} "
                f"junctions (down to {got['min_pressure']:.1f} {got['pressure_unit']}), more "
                f"than without the break")
        caveats.append(f"with this pipe closed {what}: "
                       + ("pressure-driven demands mend it; uncomment the hydraulics line "
                          "above with it" if pda else
                          "pressure-driven demands do not mend it either; the run's results "
                          "with this break are not physical"))
    if idle:
        caveats.append("in the fault-free run this pipe carries (almost) no water over the "
                       "break's hours: closing it changes nothing there, and the residual "
                       "detector cannot see it")
    return (0, diverged, extra, idle), tuple(caveats), pda


def break_candidate(scenario, network, zones: dict[str, list[str]],
                    window: tuple[float, float]) -> BreakTemplate | None:
    """The template's break (the module docstring), or None when the network has no pipe to
    break next to a booster. Where every candidate tried stops EPANET, the first, with that
    caveat (:func:`fault_comment` then writes no fault to uncomment).

    Parameters
    ----------
    scenario : Scenario
        Its boosters, duration, control step and demand model are used.
    network : Network
    zones : dict
        Booster id -> the monitored nodes it holds (the critical-pipe test's zones).
    window : (float, float)
        The evaluation window, s.
    """
    from dwqc_cli.hydraulics import operational_states
    from dwqc_cli.hydraulics.physical import pressure_check

    cands = _candidates(scenario, network, zones)
    normal = operational_states(scenario, network)[0]
    if not cands or not normal.ok:
        return None
    times = break_times(window)
    base = pressure_check(normal.record.pressure, network, scenario.hydraulics.demand_model,
                          normal.record.flow)
    best = None
    for k, (link, why) in enumerate(cands[:MAX_TRIED]):
        rank, caveats, pda = _judge(scenario, network, link, times, normal, base)
        if best is None or (rank, k) < best[0]:
            best = ((rank, k), BreakTemplate(link, why, *times, caveats, pda,
                                             fails=bool(rank[0])))
        if not any(rank):
            break
    return replace(best[1], tried=k + 1)


def fault_comment(t: BreakTemplate) -> list[str]:
    """YAML comment lines of the template's break, to uncomment (or, where EPANET cannot run
    the network with it, why there is none)."""
    from dwqc_cli.planning.faults import FAULT_EVERY_S
    if t.fails:
        return [f"# Fault tolerance: no pipe break to uncomment: EPANET cannot balance the "
                f"network with any of the {t.tried} pipes tried closed (the first, {t.link}: "
                f"{t.why}; {t.caveats[0]}). Where the .inp says UNBALANCED STOP, UNBALANCED "
                f"CONTINUE 10 lets EPANET go on (check the hydraulics it then gives)."]
    out = [f"# Fault tolerance: to study a break of pipe {t.link} ({t.why}), uncomment:",
           "# faults:",
           f"#   - {{id: break_{t.link}, type: pipe_break, link: '{t.link}', start: "
           f"'{clock_hm(t.start_s)}', end: '{clock_hm(t.end_s)}'}}"]
    if t.needs_pda:
        out.append("# hydraulics: {demand_model: PDA}")
    out += [f"#   (note: {c})" for c in t.caveats]
    out += ["#   (the controller's fault detection is residual: the broken pipe reads no flow "
            "while its ends' heads part, and its repair the pipe flowing or its ends meeting;",
            "#   a booster the break cuts off holds its value (emergency: strategy hold): no "
            "water passes it, and the first water after the repair is dosed;",
            "#   the plan made before the run is then also judged with the break starting "
            f"every {FAULT_EVERY_S / 3600:g} h of the window, whatever its start here, and may "
            "dose more to survive it;",
            "#   change name: as well, or the run with the break replaces the fault-free one in "
            "runs/<name>)"]
    return out
