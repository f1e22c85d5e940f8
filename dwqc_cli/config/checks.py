"""Checks of a scenario against its network: every id exists, times inside the duration,
bounds ordered. :func:`check_scenario` returns every problem at once, one line each."""

from __future__ import annotations

from dwqc_cli.config.models import (BoosterFailure, ConstantController, PipeBreak, PipeLeak,
                                    PumpFailure, Scenario, SensorFault, ValveFault)


def resolved_duration(scenario: Scenario, network) -> float:
    return float(scenario.time.duration if scenario.time.duration is not None else network.duration_s)


def evaluation_window(scenario: Scenario, duration_s: float) -> tuple[float, float]:
    """[start, end] s of the KPI window: the scenario's, else [6 h, 30 h] clipped to the run."""
    start = scenario.evaluation.start
    end = scenario.evaluation.end
    if start is None:
        start = min(6 * 3600.0, duration_s / 4)
    if end is None:
        end = min(30 * 3600.0, duration_s)
    return float(start), float(end)


def check_scenario(scenario: Scenario, network, file: str) -> list[str]:
    """All problems of ``scenario`` against ``network`` (a :class:`~dwqc_cli.plant.Network`)."""
    out: list[str] = []

    def bad(field: str, msg: str, fix: str) -> None:
        out.append(f"{file}: {field}: {msg} (fix: {fix})")

    duration = resolved_duration(scenario, network)
    dt = scenario.time.control_step
    if duration <= 0:
        bad("time.duration", "the run has zero duration", "set time.duration (e.g. 48h)")
    if dt > duration > 0:
        bad("time.control_step", f"control step {dt:g} s exceeds the duration {duration:g} s",
            "use a shorter control step")
    elif duration > 0 and abs(duration / dt - round(duration / dt)) > 1e-9:
        bad("time.control_step", f"duration {duration:g} s is not a whole number of control steps "
            f"of {dt:g} s", "choose a control step that divides the duration")
    if abs(dt - round(dt)) > 1e-9:
        bad("time.control_step", f"{dt:g} s is not a whole number of seconds",
            "EPANET steps in whole seconds")

    def node(field: str, nid: str, what: str, allowed: tuple[str, ...] | None = None) -> bool:
        if not network.has_node(nid):
            bad(field, f"{what} '{nid}' is not a node of {network.path.name}",
                "use a node id from the .inp's [JUNCTIONS], [TANKS] or [RESERVOIRS]")
            return False
        if allowed and network.node_type(nid) not in allowed:
            bad(field, f"{what} '{nid}' is a {network.node_type(nid)}",
                f"use a {' or '.join(allowed)}")
            return False
        return True

    def link(field: str, lid: str, what: str, allowed: tuple[str, ...] | None = None) -> bool:
        if not network.has_link(lid):
            bad(field, f"{what} '{lid}' is not a link of {network.path.name}",
                "use a link id from the .inp's [PIPES], [PUMPS] or [VALVES]")
            return False
        if allowed and network.link_type(lid) not in allowed:
            bad(field, f"{what} '{lid}' is a {network.link_type(lid)}",
                f"use a {' or '.join(allowed)} id")
            return False
        return True

    for k, b in enumerate(scenario.boosters):
        node(f"boosters[{k}].node", b.node, "booster node", ("junction", "tank"))
    for k, m in enumerate(scenario.monitored):
        node(f"monitored[{k}].node", m.node, "monitored node")
    if isinstance(scenario.controller, ConstantController):
        for nid in scenario.controller.values:
            if nid not in scenario.booster_ids:
                bad(f"controller.values.{nid}", f"'{nid}' is not one of the scenario's boosters",
                    "list it under boosters or remove it")

    for k, f in enumerate(scenario.faults):
        where = f"faults[{k}] ({f.id})"
        if f.start >= duration:
            bad(f"{where}.start", f"starts at {f.start:g} s, at or after the end of the run "
                f"({duration:g} s)", "start the fault inside the duration")
        if f.end is not None and f.end > duration:
            bad(f"{where}.end", f"ends at {f.end:g} s, after the end of the run ({duration:g} s)",
                "end it inside the duration or omit 'end' (no repair)")
        if isinstance(f, PipeBreak):
            if link(f"{where}.link", f.link, "broken pipe", ("pipe",)) and f.outflow and f.outflow.node:
                if f.outflow.node not in network.link_ends(f.link):
                    bad(f"{where}.outflow.node", f"'{f.outflow.node}' is not an end of pipe {f.link}",
                        f"use one of {', '.join(network.link_ends(f.link))}")
        elif isinstance(f, PipeLeak):
            if link(f"{where}.link", f.link, "leaking pipe", ("pipe",)) and f.node:
                if f.node not in network.link_ends(f.link):
                    bad(f"{where}.node", f"'{f.node}' is not an end of pipe {f.link}",
                        f"use one of {', '.join(network.link_ends(f.link))}")
        elif isinstance(f, ValveFault):
            link(f"{where}.link", f.link, "valve", ("valve", "pipe"))
        elif isinstance(f, PumpFailure):
            link(f"{where}.link", f.link, "pump", ("pump",))
        elif isinstance(f, BoosterFailure):
            if f.node not in scenario.booster_ids:
                bad(f"{where}.node", f"'{f.node}' is not one of the scenario's boosters",
                    "name a node listed under boosters")
        elif isinstance(f, SensorFault):
            if f.variable == "chlorine":
                if f.node not in scenario.monitored_ids:
                    bad(f"{where}.node", f"chlorine sensor '{f.node}' is not a monitored node",
                        "name a node listed under monitored")
            elif f.variable == "pressure":
                node(f"{where}.node", f.node, "pressure sensor node")
            else:
                link(f"{where}.link", f.link, "flow sensor link")

    start, end = evaluation_window(scenario, duration)
    if not 0 <= start < end <= duration + 1e-9:
        bad("evaluation", f"window [{start:g}, {end:g}] s is not inside the run [0, {duration:g}] s",
            "choose evaluation.start < evaluation.end within the duration")

    if scenario.quality is not None:
        q = scenario.quality
        if isinstance(q.initial, dict):
            for nid in q.initial:
                node(f"quality.initial.{nid}", nid, "node")
        for k, s in enumerate(q.sources):
            node(f"quality.sources[{k}].node", s.node, "source node")
    elif scenario.boosters and not network.has_chlorine:
        bad("quality", f"{network.path.name} has no chlorine set up (quality type "
            f"{network.quality_name or 'NONE'})",
            "add a 'quality:' section with bulk_coeff, wall_coeff, initial and sources")
    return out
