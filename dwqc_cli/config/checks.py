"""Checks of a scenario against its network: every id exists, times inside the duration,
bounds ordered. :func:`check_scenario` returns every problem at once, one line each."""

from __future__ import annotations

import re

from dwqc_cli.config.limits import memory_problems
from dwqc_cli.config.models import (BoosterFailure, ConstantSettings, PipeBreak, PipeLeak,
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


MAX_DURATION_S = 366 * 86400.0
"""Longest run dwqc accepts: 366 days (plus the prediction horizon)."""
MAX_CONTROL_STEPS = 100_000
"""Most control steps of one run, prediction horizon included (347 days at 5 min)."""
MAX_RECORD_BYTES = 4 << 30
"""Largest in-memory record of a run (float64 series x steps); also at most half the RAM."""


def _physical_memory() -> int | None:
    try:
        import os
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def run_size(scenario: Scenario, network) -> tuple[int, int, int]:
    """(control steps incl. the prediction horizon, recorded series, record bytes) of a run:
    the closed loop keeps chlorine (true and measured) at monitored nodes, injections, the
    recorded quality nodes, every link's flow and every node's pressure per step."""
    duration = resolved_duration(scenario, network)
    horizon = float(getattr(scenario.controller, "prediction_horizon", 0.0) or 0.0)
    dt = scenario.time.control_step
    steps = int(min((duration + horizon) / dt, 1e15)) + 1
    nm, nb = len(scenario.monitored), len(scenario.boosters)
    nq = network.n_nodes if scenario.outputs.nodes == "all" else len(
        set(scenario.monitored_ids) | set(scenario.booster_ids))
    series = 2 * nm + nb + nq + network.n_links + network.n_nodes
    return steps, series, 8 * steps * series


def size_problems(scenario: Scenario, network, file: str) -> list[str]:
    """A run too long or too large to record (limits :data:`MAX_DURATION_S`,
    :data:`MAX_CONTROL_STEPS`, :data:`MAX_RECORD_BYTES` and half the machine's memory), refused
    up front with the estimate."""
    duration = resolved_duration(scenario, network)
    if duration <= 0:
        return []
    steps, series, nbytes = run_size(scenario, network)
    out = []
    if duration > MAX_DURATION_S:
        out.append(f"{file}: time.duration: {duration:g} s ({duration / 86400:.1f} days) is longer "
                   f"than the {MAX_DURATION_S / 86400:g} days dwqc runs (fix: split the run or "
                   "shorten time.duration)")
    if steps > MAX_CONTROL_STEPS:
        out.append(f"{file}: time.control_step: {steps} control steps (duration + prediction "
                   f"horizon) exceed the limit of {MAX_CONTROL_STEPS} (fix: a longer "
                   "time.control_step or a shorter time.duration)")
    mem = _physical_memory()
    limit = min(MAX_RECORD_BYTES, mem // 2) if mem else MAX_RECORD_BYTES
    if nbytes > limit:
        out.append(f"{file}: time.duration: the run would record {steps} steps x {series} series "
                   f"= {nbytes / 2**30:.1f} GiB, more than the {limit / 2**30:.1f} GiB allowed "
                   "(fix: shorten time.duration, a longer time.control_step, or outputs.nodes: "
                   "monitored)")
    return out


def output_problems(scenario: Scenario, file: str) -> list[str]:
    """The run directory ``simulate`` would write without ``--out`` (``outputs.dir``, else
    ``runs/<name>``, relative to where dwqc runs) must be new, empty or a dwqc run directory."""
    from pathlib import Path

    from dwqc_cli.errors import ScenarioError
    from dwqc_cli.io import check_output_target
    field = "outputs.dir" if scenario.outputs.dir else "name"
    target = Path(scenario.outputs.dir) if scenario.outputs.dir else Path("runs") / (scenario.name or "run")
    try:
        check_output_target(target)
    except ScenarioError as exc:
        return [f"{file}: {field}: run directory {exc.message} (fix: {exc.fix})"]
    return []


def _conflicting_valve_faults(scenario: Scenario, file: str) -> list[str]:
    """Overlapping valve faults on one link that disagree (stuck open and stuck closed, or two
    settings) have no defined combined effect: refused. Overlaps that agree, and a closing
    fault over a stuck-open valve (closed wins), compose (:mod:`dwqc_cli.plant.faults`)."""
    out = []
    vf = [(k, f) for k, f in enumerate(scenario.faults) if f.type == "valve_fault"]
    for a, (ka, fa) in enumerate(vf):
        for kb, fb in vf[a + 1:]:
            if fa.link != fb.link:
                continue
            overlap = (fa.start < (fb.end if fb.end is not None else float("inf"))
                       and fb.start < (fa.end if fa.end is not None else float("inf")))
            if overlap and (fa.status, fa.setting) != (fb.status, fb.setting):
                out.append(f"{file}: faults[{kb}] ({fb.id}): overlaps faults[{ka}] ({fa.id}) on "
                           f"link {fb.link} with a different status or setting, which has no "
                           "defined combined effect (fix: make the windows not overlap, or give "
                           "both the same status/setting)")
    return out


class _Problems:
    """Collects one-line problems of a scenario file against its network."""

    def __init__(self, network, file: str):
        self.net = network
        self.file = file
        self.out: list[str] = []

    def bad(self, field: str, msg: str, fix: str) -> None:
        self.out.append(f"{self.file}: {field}: {msg} (fix: {fix})")

    def node(self, field: str, nid: str, what: str, allowed: tuple[str, ...] | None = None) -> bool:
        net = self.net
        if not net.has_node(nid):
            self.bad(field, f"{what} '{nid}' is not a node of {net.path.name}",
                     "use a node id from the .inp's [JUNCTIONS], [TANKS] or [RESERVOIRS]")
            return False
        if allowed and net.node_type(nid) not in allowed:
            self.bad(field, f"{what} '{nid}' is a {net.node_type(nid)}",
                     f"use a {' or '.join(allowed)}")
            return False
        return True

    def link(self, field: str, lid: str, what: str, allowed: tuple[str, ...] | None = None) -> bool:
        net = self.net
        if not net.has_link(lid):
            self.bad(field, f"{what} '{lid}' is not a link of {net.path.name}",
                     "use a link id from the .inp's [PIPES], [PUMPS] or [VALVES]")
            return False
        if allowed and net.link_type(lid) not in allowed:
            self.bad(field, f"{what} '{lid}' is a {net.link_type(lid)}",
                     f"use a {' or '.join(allowed)} id")
            return False
        return True


def _check_time(p: _Problems, scenario: Scenario, duration: float) -> None:
    dt = scenario.time.control_step
    if duration <= 0:
        p.bad("time.duration", "the run has zero duration", "set time.duration (e.g. 48h)")
    if dt > duration > 0:
        p.bad("time.control_step", f"control step {dt:g} s exceeds the duration {duration:g} s",
              "use a shorter control step")
    elif duration > 0 and abs(duration / dt - round(duration / dt)) > 1e-9:
        p.bad("time.control_step", f"duration {duration:g} s is not a whole number of control "
              f"steps of {dt:g} s", "choose a control step that divides the duration")
    if abs(dt - round(dt)) > 1e-9:
        p.bad("time.control_step", f"{dt:g} s is not a whole number of seconds",
              "EPANET steps in whole seconds")
    p.out.extend(size_problems(scenario, p.net, p.file))
    start, end = evaluation_window(scenario, duration)
    if not 0 <= start < end <= duration + 1e-9:
        p.bad("evaluation", f"window [{start:g}, {end:g}] s is not inside the run "
              f"[0, {duration:g}] s", "choose evaluation.start < evaluation.end within the duration")


NO_BOOSTER_AT = {
    "reservoir": "a reservoir is a fixed source (its chlorine is the water's own, not a dose "
                 "dwqc sets)",
    "tank": "a dose into a tank mixes into its stored volume and leaves over its residence time "
            "(hours to days), which the controller's models do not describe",
}
"""Node types a booster cannot sit at, and why."""


def _check_elements(p: _Problems, scenario: Scenario) -> None:
    """Boosters, monitored nodes, the controller's needs and the chlorine set-up."""
    for k, b in enumerate(scenario.boosters):
        if p.node(f"boosters[{k}].node", b.node, "booster node"):
            why = NO_BOOSTER_AT.get(p.net.node_type(b.node))
            if why:
                p.bad(f"boosters[{k}].node", f"booster node '{b.node}' is a "
                      f"{p.net.node_type(b.node)}: {why}",
                      "put the booster at a junction (e.g. the one downstream of it)")
    for k, m in enumerate(scenario.monitored):
        if p.node(f"monitored[{k}].node", m.node, "monitored node") and \
                p.net.node_type(m.node) == "reservoir":
            p.bad(f"monitored[{k}].node", f"monitored node '{m.node}' is a reservoir: its "
                  "chlorine is the source's own, which no booster changes",
                  "monitor a junction or tank the water reaches")
    ctype = getattr(scenario.controller, "type", "none")
    if type(scenario.controller).acts:
        if not scenario.boosters:
            p.bad("boosters", f"a '{ctype}' controller needs at least one booster",
                  "list the boosters it sets, or use controller type none")
        if not scenario.monitored:
            p.bad("monitored", f"a '{ctype}' controller needs at least one monitored node",
                  "list the nodes whose chlorine it keeps in the band")
    if isinstance(scenario.controller, ConstantSettings):
        for nid in scenario.controller.values:
            if nid not in scenario.booster_ids:
                p.bad(f"controller.values.{nid}", f"'{nid}' is not one of the scenario's "
                      "boosters", "list it under boosters or remove it")
    net = p.net
    if scenario.quality is not None:
        q = scenario.quality
        if isinstance(q.initial, dict):
            for nid in q.initial:
                p.node(f"quality.initial.{nid}", nid, "node")
        for k, s in enumerate(q.sources):
            p.node(f"quality.sources[{k}].node", s.node, "source node")
    elif scenario.boosters and not net.has_chlorine:
        p.bad("quality", f"{net.path.name} has no chlorine set up (quality type "
              f"{net.quality_name or 'NONE'})",
              "add a 'quality:' section with bulk_coeff, wall_coeff, initial and sources")


def _check_fault(p: _Problems, scenario: Scenario, k: int, f, duration: float) -> None:
    net = p.net
    where = f"faults[{k}] ({f.id})"
    if f.start >= duration:
        p.bad(f"{where}.start", f"starts at {f.start:g} s, at or after the end of the run "
              f"({duration:g} s)", "start the fault inside the duration")
    if f.end is not None and f.end > duration:
        p.bad(f"{where}.end", f"ends at {f.end:g} s, after the end of the run ({duration:g} s)",
              "end it inside the duration or omit 'end' (no repair)")
    if isinstance(f, (PipeBreak, ValveFault)) and net.has_link(f.link):
        _check_changes_something(p, scenario, where, f)
    if isinstance(f, PipeBreak):
        if p.link(f"{where}.link", f.link, "broken pipe", ("pipe",)) and f.outflow and f.outflow.node:
            if f.outflow.node not in net.link_ends(f.link):
                p.bad(f"{where}.outflow.node", f"'{f.outflow.node}' is not an end of pipe "
                      f"{f.link}", f"use one of {', '.join(net.link_ends(f.link))}")
    elif isinstance(f, PipeLeak):
        if p.link(f"{where}.link", f.link, "leaking pipe", ("pipe",)) and f.node:
            if f.node not in net.link_ends(f.link):
                p.bad(f"{where}.node", f"'{f.node}' is not an end of pipe {f.link}",
                      f"use one of {', '.join(net.link_ends(f.link))}")
    elif isinstance(f, ValveFault):
        p.link(f"{where}.link", f.link, "valve", ("valve", "pipe"))
    elif isinstance(f, PumpFailure):
        p.link(f"{where}.link", f.link, "pump", ("pump",))
    elif isinstance(f, BoosterFailure):
        if f.node not in scenario.booster_ids:
            p.bad(f"{where}.node", f"'{f.node}' is not one of the scenario's boosters",
                  "name a node listed under boosters")
    elif isinstance(f, SensorFault):
        ctype = getattr(scenario.controller, "type", "none")
        if ctype in ("none", "constant", "clairvoyant"):
            p.bad(where, f"a sensor fault changes only what the controller reads, and a "
                  f"'{ctype}' controller reads no measurement: it changes nothing",
                  "use a controller that reads the sensors (pi, rfmpc) or remove the fault")
        if f.variable == "chlorine":
            if f.node not in scenario.monitored_ids:
                p.bad(f"{where}.node", f"chlorine sensor '{f.node}' is not a monitored node",
                      "name a node listed under monitored")
        elif f.variable == "pressure":
            p.node(f"{where}.node", f.node, "pressure sensor node")
        else:
            p.link(f"{where}.link", f.link, "flow sensor link")


def _check_changes_something(p: _Problems, scenario: Scenario, where: str, f) -> None:
    """A break or a closing valve fault on a pipe the .inp already closes, or a valve stuck
    open on a pipe that is open and closed by no other fault, changes nothing: refused."""
    net = p.net
    if net.link_type(f.link) != "pipe":
        return
    is_open = bool(net.initial_status[net.link_index(f.link)])
    closes = isinstance(f, PipeBreak) or getattr(f, "status", None) == "closed"
    if closes and not is_open and not getattr(getattr(f, "outflow", None), "coefficient", 0):
        p.bad(f"{where}.link", f"pipe {f.link} is closed in {net.path.name} already, so this "
              "fault changes nothing", "name a pipe that is open, or open it in the .inp")
    elif getattr(f, "status", None) == "open" and is_open and not any(
            g is not f and getattr(g, "link", None) == f.link and g.type in
            ("pipe_break", "valve_fault", "pipe_leak") for g in scenario.faults):
        p.bad(f"{where}.status", f"pipe {f.link} is open in {net.path.name} and no other fault "
              "closes it, so a valve stuck open changes nothing",
              "use status: closed or a setting, or remove the fault")


def check_scenario(scenario: Scenario, network, file: str) -> list[str]:
    """All problems of ``scenario`` against ``network`` (a :class:`~dwqc_cli.plant.Network`):
    times and run size, elements, each fault, faults that cannot compose."""
    p = _Problems(network, file)
    duration = resolved_duration(scenario, network)
    _check_time(p, scenario, duration)
    if duration > 0:        # (config/limits.py)
        p.out.extend(memory_problems(scenario, network, file, run_size(scenario, network)))
    _check_elements(p, scenario)
    for k, f in enumerate(scenario.faults):
        _check_fault(p, scenario, k, f, duration)
    p.out.extend(_conflicting_valve_faults(scenario, file))
    return p.out


def with_network_problems(exc, network_of) -> "Exception":
    """A schema error of a scenario file (a :class:`ScenarioError`), with the network checks'
    problems of what did validate (``exc.partial``, read with ``network_of(loaded)``) added,
    so that a file's problems are reported at once."""
    from dwqc_cli.errors import ScenarioError
    partial = getattr(exc, "partial", None)
    first = list(exc.problems or [exc.one_line()])
    problems = list(first)
    if partial is not None:
        try:
            net = network_of(partial)
        except ScenarioError as net_exc:
            extra = net_exc.problems or [net_exc.one_line()]
        else:
            extra = check_scenario(partial.scenario, net, str(partial.path))
        # a field the schema's problems say was misspelt ("did you mean 'monitored'?") is
        # missing from what validated: its own problem is that typo's consequence, not news
        typos = re.findall(r"did you mean '([^']+)'", " ".join(first))
        problems += [p for p in extra if p not in problems
                     and not any(f": {k}:" in p or f": {k} (" in p for k in typos)]
    if len(problems) == len(first):
        return exc
    return ScenarioError.of(problems)
