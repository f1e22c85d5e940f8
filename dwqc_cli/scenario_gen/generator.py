"""The scenario generator (see the package docstring for the rules and defaults); the times
and how the YAML writes them are in ``timing.py``, the hold test in ``hold.py``.

Long because every decision the YAML's comments explain (boosters, monitored nodes, bounds,
step, look-ahead, mode) is made here in the order it is written, each from the one before."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.sparse.csgraph import shortest_path

from dwqc_cli.config import Scenario
from dwqc_cli.config.models import DEFAULT_SAFETY_ZONE_MG_L, Monitored
from dwqc_cli.config.checks import check_scenario
from dwqc_cli.errors import ScenarioError
from dwqc_cli.plant import Network, read_network
from dwqc_cli.scenario_gen.chlorine import DEFAULT_BULK_PER_DAY, DEFAULT_WALL_M_PER_DAY, chlorine_setup
from dwqc_cli.partition import Thresholds
from dwqc_cli.scenario_gen.hold import (HOLD_MAX_DELAY_S, HOLD_MIN_GAIN,  # noqa: F401
                                        _basic_hold, _pair_stats, _pair_stats_gain_only)
from dwqc_cli.scenario_gen.spread import _adjacency, farthest_points
from dwqc_cli.scenario_gen.timing import (clock_units, duration_text, evaluation_note,
                                          fit_span, hydraulics_stop,
                                          horizon_for, latest_arrival, warm_up_s)

MIN_SHARE = Thresholds().min_share    # the partition's "controls" test, one threshold
DEFAULT_SOURCE_MG_L = 0.3      # the default band's centre (sources and initial use the band's)
DEFAULT_INITIAL_MG_L = 0.3
MAX_BOOSTER_CANDIDATES = 300
# Why these values: docs/generator.md; what they measured: CHANGELOG.md.
# Large networks (more junctions than LARGE_JUNCTIONS): control step (s) and prediction/control
# horizon (s) written for them (the path kernel and the MPC QPs scale with run + Hp steps)
LARGE_JUNCTIONS = 300
LARGE_CONTROL_STEP_S = 600.0
LARGE_HORIZON_S = 43200.0
# RFMPC weights.u written: cost per (mg/L)^2 of (u - plan)^2, per move block (docs/generator.md)
U_WEIGHT = 10.0
# booster upper bound: at most max(REGIME_FACTOR x, + REGIME_MARGIN_MG_L mg/L) its best
# constant dosing (the regime identification excites and the MPC keeps)
REGIME_FACTOR = 1.25
REGIME_MARGIN_MG_L = 0.1
# boosters whose water both reach one held node with at least this mean gain each (mg/L per
# mg/L, computed additively, so a SETPOINT booster's inflow counts) are planned together
COUPLE_MIN_GAIN = 0.05


@dataclass(frozen=True)
class GeneratedScenario:
    """A generated scenario: the validated model, its YAML text and what was decided."""

    scenario: Scenario
    yaml_text: str
    boosters: list[str]
    monitored: list[str]
    controlled: list[str]          # monitored nodes some booster controls
    chlorine_added: bool
    stages_s: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    not_held: dict[str, str] = field(default_factory=dict)   # monitored node -> why not held
    # monitored nodes no booster's water reaches for half of the window (the partition's test)
    unreached: list[str] = field(default_factory=list)
    constant_values: dict[str, float] = field(default_factory=dict)  # best constant dosing


def _near_boosters(net: Network, chosen: list[str], consumers: list[int], pool: list[str],
                   n: int) -> list[str]:
    """The pool plus up to ``n`` consumer junctions nearest the boosters (hop distance, the
    boosters' own neighbourhoods first): a pool spread over a large network holds few nodes a
    handful of boosters reach."""
    adj = _adjacency(net)
    src = [net.node_index(c) for c in chosen]
    dist = shortest_path(adj, unweighted=True, indices=src, directed=False).min(axis=0)
    taken = set(pool) | set(chosen)
    near = sorted((i for i in consumers if net.node_ids[i] not in taken and np.isfinite(dist[i])),
                  key=lambda i: dist[i])
    return pool + [net.node_ids[i] for i in near[:n]]


def _pick_monitored(net: Network, pool: list[str], mean: np.ndarray, ok: np.ndarray,
                    best: np.ndarray, why: list[str], m: int, seeds: list[int],
                    band: tuple[float, float]) -> tuple[list[int], list[str]]:
    """Up to ``m`` pool positions, spread (farthest-point order from the boosters), each
    accepted only if its best booster's gains over the nodes accepted for it stay within
    (low + 0.02) / (high - 0.02) of each other (one booster setting holds all of them in band;
    a node at gain 0.05 next to one at 0.7 is not held). Reasons updated in ``why``."""
    ratio = min(0.9, (band[0] + 0.02) / max(band[1] - 0.02, 1e-6))
    idx = [net.node_index(p) for p in pool]
    cand = [idx[j] for j in range(len(pool)) if ok[j]]
    order = farthest_points(net, cand, len(cand), seeds=seeds)
    pos = {i: j for j, i in enumerate(idx)}
    # every booster that holds a candidate gets its first (farthest-order) one before any
    # booster gets a second: a booster placed for its nodes must not end with none monitored
    firsts, seen = [], set()
    for i in order:
        if int(best[pos[i]]) not in seen:
            seen.add(int(best[pos[i]]))
            firsts.append(i)
    chosen_first = set(firsts)
    order = firsts + [i for i in order if i not in chosen_first]
    rng: dict[int, tuple[float, float]] = {}
    picked = []
    for i in order:
        j = pos[i]
        b, g = int(best[j]), float(mean[best[j], j])
        lo, hi = rng.get(b, (g, g))
        lo, hi = min(lo, g), max(hi, g)
        if lo < ratio * hi:
            why[j] = (f"{g:.0%} of its booster's added chlorine arrives there, against "
                      f"{rng[b][0]:.0%}-{rng[b][1]:.0%} at the booster's other held nodes: no "
                      f"one set-point holds both in band")
            continue
        rng[b] = (lo, hi)
        picked.append(j)
        if len(picked) >= m:
            break
    return picked, why


def _controller(controller: str, mode: str, dt: float, hp: float, values: dict) -> dict:
    """Controller section: RFMPC with the measured horizon and benchmark-style blocking
    (every step for the first 30 min, then ~12 moves over the horizon)."""
    if controller == "constant":
        return {"type": "constant", "values": values}
    if controller != "rfmpc":
        return {"type": controller}
    return {"type": "rfmpc", "mode": mode, "prediction_horizon": hp, "control_horizon": hp,
            "move_blocking": max(1, int(round(hp / 12 / dt))), "head_blocking": 1,
            "head_span": 1800.0, "feedforward": "plant_schedule", "weights": {"u": U_WEIGHT},
            "fault_detection": {"mode": "residual"},
            # a booster a fault cuts off passes no water: holding its value costs no chlorine,
            # and the first water after the repair is dosed ("off" sends it out undosed)
            "emergency": {"strategy": "hold"}}


def _spare_boosters(sc: Scenario, net: Network, chosen: list[str], cand: list[str],
                    pool: list[str], k: int) -> tuple[list[str], list[str]]:
    """Coverage saturated: up to ``k`` more candidates where they hold the most pool nodes
    (mean gain >= HOLD_MIN_GAIN, ties by total gain); none that controls nothing."""
    rest = [c for c in cand if c not in chosen]
    if not rest or k <= 0:
        return [], []
    mean, share, _d = _pair_stats_gain_only(sc, net, rest, pool)
    score = ((mean >= HOLD_MIN_GAIN) & (share >= 0.5)).sum(axis=1) + 1e-3 * mean.sum(axis=1)
    order = [i for i in np.argsort(-score) if score[i] >= 1]
    picked = [rest[i] for i in order[:k]]
    return picked, [f"{rest[i]} holds {int(score[i])} candidate nodes" for i in order[:k]]


def _choose_boosters(net: Network, sc_pool: Scenario, k: int, pool: list[str],
                     junctions: list[int], notes: list[str]) -> list[str]:
    """Greedy coverage (partition.select_boosters) over spread candidates and every junction
    next to a reservoir or tank; when coverage saturates, the rest only where they hold nodes."""
    from dwqc_cli.partition import select_boosters

    near_src = set()
    for a, b in net.link_nodes:
        for x, y in ((a, b), (b, a)):
            if net.node_types[x] in ("reservoir", "tank") and net.node_types[y] == "junction":
                near_src.add(int(y))
    spread = farthest_points(net, junctions, min(len(junctions), MAX_BOOSTER_CANDIDATES))
    cand_all = [net.node_ids[i] for i in dict.fromkeys([*sorted(near_src), *spread])]
    cand = [c for c in cand_all if c not in pool] or cand_all
    chosen = select_boosters(sc_pool, k, net, candidates=cand)
    notes.append(f"Boosters {', '.join(chosen)}: picked one at a time, each where it holds "
                 f"the most of the {len(pool)} candidate monitored nodes not yet held "
                 f"(normal operation, no faults).")
    if len(chosen) < k:
        more, why = _spare_boosters(sc_pool, net, chosen, cand_all, pool, k - len(chosen))
        chosen += more
        notes.append(f"After {len(chosen) - len(more)} booster(s) no new candidate node could be "
                     "held; " + (f"the rest placed where they hold the most candidate nodes: "
                                 f"{'; '.join(why)}."
                        if more else "no other candidate holds a node: none added."))
    return chosen


def _bounds(chosen: list[str], mean: np.ndarray, held: list[int], best: np.ndarray,
            band: tuple[float, float], u_max: float) -> dict[str, float]:
    """u_max per booster: 1.25 x the level that lifts its weakest held node to the band's high
    (gain from the partition), within [high, u_max], rounded up to 0.05 mg/L."""
    out = {}
    for b, bid in enumerate(chosen):
        g = [float(mean[b, j]) for j in held if int(best[j]) == b]
        need = 1.25 * band[1] / max(min(g), 1e-3) if g else u_max
        out[bid] = float(min(u_max, max(band[1], np.ceil(need * 20) / 20)))
    return out


def new_scenario(inp: str | Path, boosters: int, monitored: int, *, out: str | Path | None = None,
                 controller: str = "rfmpc", mode: str | None = None, duration_h: float = 24.0,
                 band: tuple[float, float] = (0.2, 0.4), u_max: float = 1.0,
                 name: str | None = None, control_step_s: float | None = None,
                 horizon_s: float | None = None, baseline: bool = True,
                 booster_type: str = "SETPOINT") -> GeneratedScenario:
    """Generate (not write) a scenario for ``inp`` with ``boosters`` boosters and ``monitored``
    monitored nodes (see the package docstring for every rule). ``out`` is where the YAML will
    live (its ``network:`` is relative to it). ``control_step_s`` (default 300 s, 600 s above
    LARGE_JUNCTIONS junctions), ``horizon_s`` (default: from the measured delays) and ``mode``
    (default: decentralized when the partition's regions separate) override the generator.
    ``baseline``: run the best-constant search (EPANET runs) for the boosters' initial values.
    ``booster_type``: SETPOINT (outlet held at the set-point, the thesis) or FLOWPACED (a dose
    added to the inflow; values are then doses, mg/L)."""
    if booster_type not in ("SETPOINT", "FLOWPACED"):
        raise ScenarioError(f"booster type {booster_type!r} is not SETPOINT or FLOWPACED",
                            fix="pass --booster-type SETPOINT or FLOWPACED")
    if not (0.0 < band[0] < band[1]):
        raise ScenarioError(f"--band {band[0]:g} {band[1]:g}: LOW must be above 0 and below "
                            "HIGH", fix="pass --band LOW HIGH in mg/L, e.g. --band 0.2 0.4")
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    inp = Path(inp).resolve()
    net = read_network(inp)
    junctions = [i for i, t in enumerate(net.node_types) if t == "junction"]
    _check_counts(boosters, monitored, junctions, net, duration_h, inp)
    large = len(junctions) > LARGE_JUNCTIONS
    dt, why = _control_step(net, large, control_step_s, boosters, duration_h * 3600.0)
    notes = [f"Control step {duration_text(dt)}: " + why,
             f"Band {band[0]:g}-{band[1]:g} mg/L (--band; default 0.2-0.4): the boosters, "
             "monitored nodes, bounds and best constant below are chosen for it, so generate "
             "again rather than edit it."]
    chl = chlorine_setup(net, band)
    notes += chl.notes
    warns: list[str] = list(chl.warnings)
    consumers = [i for i in junctions if net.base_demand[i] > 0] or junctions
    pool = [net.node_ids[i] for i in
            farthest_points(net, consumers, min(len(consumers), max(5 * monitored, 50)))]
    base = {"name": name or inp.stem,
            "description": f"Generated by 'dwqc scenario new' for {inp.name}: {boosters} "
                           f"boosters, {monitored} monitored nodes.",
            "network": str(inp), "time": {"duration": duration_h * 3600.0, "control_step": dt},
            "band": {"low": band[0], "high": band[1]}, "boosters": [],
            "monitored": [{"node": n} for n in pool], "controller": {"type": "none"}}
    if chl.quality:
        base["quality"] = chl.quality
    sc_pool = Scenario.model_validate(base)
    stages["setup_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    chosen = _choose_boosters(net, sc_pool, boosters, pool, junctions, notes)
    pool = [p for p in pool if p not in chosen]
    sc_pool = sc_pool.model_copy(update={"monitored": [m for m in sc_pool.monitored
                                                       if m.node in pool]})
    stages["select_boosters_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    pool = _near_boosters(net, chosen, consumers, pool, 5 * monitored)
    sc_pool = sc_pool.model_copy(update={"monitored": [Monitored(node=n) for n in pool]})
    mean, share, delay, latest = _pair_stats(sc_pool, net, chosen, pool)
    ok, best, why = _basic_hold(mean, share, delay, chosen)
    seeds = [net.node_index(c) for c in chosen]
    picked, why = _pick_monitored(net, pool, mean, ok, best, why, monitored, seeds, band)
    held = list(picked)
    if len(picked) < monitored:      # fill with the best-fed of the rest, reported as not held
        rest = sorted((j for j in range(len(pool)) if j not in picked),
                      key=lambda j: -float(mean[:, j].max()))
        picked += rest[:monitored - len(picked)]
    mon = [pool[j] for j in picked]
    not_held = {pool[j]: why[j] for j in picked if j not in held}
    unreached = [pool[j] for j in picked if j not in held and share[:, j].max() < MIN_SHARE]
    stages["monitored_s"] = time.perf_counter() - t2
    d = _Draft(inp=inp, net=net, base=base, chosen=chosen, mon=mon, held=[pool[j] for j in held],
               not_held=not_held, unreached=unreached, mean=mean[:, picked], best=best[picked],
               delay=latest[:, picked], notes=notes, warns=warns, chl=chl, stages=stages,
               large=large, dt=dt)
    return _finish(d, out=out, band=band, u_max=u_max, controller=controller, mode=mode,
                   horizon_s=horizon_s, baseline=baseline, k=boosters, m=monitored, t0=t0,
                   booster_type=booster_type)


@dataclass
class _Draft:
    inp: Path
    net: Network
    base: dict
    chosen: list[str]
    mon: list[str]
    held: list[str]
    not_held: dict[str, str]
    unreached: list[str]
    mean: np.ndarray            # (B, M) mean gains to the chosen monitored nodes
    best: np.ndarray            # (M,) best booster per node
    delay: np.ndarray           # (B, M) latest arrival, s
    notes: list[str]
    warns: list[str]
    chl: object
    stages: dict
    large: bool
    dt: float
    fault: list = field(default_factory=list)      # the commented break template's lines


def _mode(d: _Draft, mode: str | None) -> str:
    """``mode`` if given, else decentralized only when the boosters fall into separate regions
    (see COUPLE_MIN_GAIN), with the note."""
    from dwqc_cli.partition.zones import zones_and_regions

    if mode is not None:
        return mode
    coupled = {b: [n for j, n in enumerate(d.mon) if n in d.held
                   and (int(d.best[j]) == i or d.mean[i, j] >= COUPLE_MIN_GAIN)]
               for i, b in enumerate(d.chosen)}
    _z, regions = zones_and_regions(coupled)
    nreg = sum(1 for r in regions if any(x in d.chosen for x in r))
    mode = "decentralized" if nreg > 1 else "centralized"
    d.notes.append(f"Mode {mode}: {nreg} group(s) of boosters whose water meets at a "
                   f"monitored node (at least {COUPLE_MIN_GAIN:.0%} of each booster's added "
                   "chlorine arrives there, also through another booster's inflow)"
                   + (": each group is planned on its own (same result, faster)" if nreg > 1
                      else ": all boosters are planned together")
                   + "; `dwqc partition` draws its regions with its own impact thresholds "
                     "over every node a booster reaches, and the controller's agents follow "
                     "the partition's zones, so either count may differ from this one.")
    return mode


def _finish(d: _Draft, *, out, band, u_max, controller, mode, horizon_s, baseline, k, m, t0,
            booster_type: str = "SETPOINT") -> GeneratedScenario:
    """Horizon, warm-up, mode, bounds, best constant, validation and the commented YAML."""
    t3 = time.perf_counter()
    net, data = d.net, dict(d.base)
    duration = float(data["time"]["duration"])
    dmax = latest_arrival(d.delay, d.best, d.mon, d.held)
    hp = horizon_for(dmax, LARGE_HORIZON_S if d.large else 86400.0)
    if horizon_s is not None:
        hp = float(horizon_s)
    asked = duration
    duration, hp = _fit_hydraulics(d, data, duration, hp)
    warm, full = warm_up_s(dmax, duration)
    full_hp = horizon_for(dmax, 86400.0)
    if horizon_s is not None:
        why_hp = "as asked"
    elif hp >= full_hp:
        why_hp = "look-ahead = 1.25 x that plus 1 h"
    else:
        large = f" on networks over {LARGE_JUNCTIONS} junctions" if d.large else ""
        why_hp = (f"1.25 x that plus 1 h would be {duration_text(full_hp)}, capped at "
                  f"{duration_text(hp)}{large}: the controller does not see its dosing arrive "
                  "at the farthest nodes")
    d.notes.append(f"Look-ahead {duration_text(hp)}: the slowest booster water reaches a "
                   f"monitored node it holds after {dmax / 3600:.1f} h ({why_hp}); the "
                   f"boosters may change every "
                   f"{duration_text(d.dt)} for the first 30 min of the look-ahead, then every "
                   f"{duration_text(max(1, int(round(hp / 12 / d.dt))) * d.dt)}. Before the "
                   f"run dwqc plans a dosing schedule for the whole day (the best one its "
                   f"network model finds, checked and corrected in EPANET, or the best constant "
                   f"dosing if that holds more); during the run the controller follows that "
                   f"plan and corrects it from the measurements (weights.u = {U_WEIGHT:g}: "
                   f"how strongly each booster is kept near its planned value).")
    data["evaluation"] = {"start": warm, "end": duration}
    d.notes.append(evaluation_note(warm, full, duration, can_extend=duration >= asked - 1e-6))
    mode = _mode(d, mode)
    idle = [b for i, b in enumerate(d.chosen)
            if not any(n in d.held and int(d.best[j]) == i for j, n in enumerate(d.mon))]
    if idle and len(idle) < len(d.chosen):
        one = len(idle) == 1
        d.warns.append(f"booster{'' if one else 's'} {', '.join(idle)} {'is' if one else 'are'} "
                       "no held monitored node's main supply (the other boosters' water "
                       "reaches every held node more strongly, or a downstream set-point resets "
                       f"{'its' if one else 'theirs'}): {'it' if one else 'they'} may control "
                       "none in 'dwqc partition' and inject almost nothing; fewer boosters "
                       "(--boosters) may hold the same nodes")
    ub = _bounds(d.chosen, d.mean, list(range(len(d.mon))) if not d.held else
                 [j for j, n in enumerate(d.mon) if n in d.held], d.best, band, u_max)
    d.notes.append("Booster limits 0..u_max: 1.25 x the set-point that lifts each booster's "
                   "weakest monitored node to the band's high (" + ", ".join(f"{b} {v:g}" for b, v in ub.items())
                   + " mg/L).")
    mid = round((band[0] + band[1]) / 2, 6)
    data["boosters"] = [{"node": b, "type": booster_type, "u_min": 0.0, "u_max": ub[b],
                         "initial": min(mid, ub[b])} for b in d.chosen]
    if booster_type == "FLOWPACED":
        d.notes.append("Boosters FLOWPACED: each adds a dose to whatever arrives, so the "
                       "network's chlorine is linear in the doses (superposition) and a booster "
                       "never masks the ones upstream of it; values below are doses, mg/L.")
    data["monitored"] = list(d.mon)
    data["controller"] = {"type": "none"}
    sc = Scenario.model_validate(data)
    values = {b: min(mid, ub[b]) for b in d.chosen}
    if baseline:
        values = _best_constant(d, sc, data, band, controller)
    d.stages["baseline_s"] = time.perf_counter() - t3
    data["controller"] = _controller(controller, mode, d.dt, hp, values)
    sc = Scenario.model_validate(data)
    problems = check_scenario(sc, net, str(d.inp))
    if problems:
        raise ScenarioError(problems[0], problems=problems)
    d.fault = _break_template(d, sc, (warm, duration))
    text = _yaml_text(d, data, out, k, m, values)
    d.stages["total_s"] = time.perf_counter() - t0
    return GeneratedScenario(scenario=sc, yaml_text=text, boosters=d.chosen, monitored=d.mon,
                             controlled=[n for n in d.mon if n not in d.not_held],
                             chlorine_added=d.chl.added, stages_s=d.stages, warnings=d.warns,
                             not_held=d.not_held, unreached=d.unreached,
                             constant_values=values)


def _control_step(net: Network, large: bool, given: float | None, boosters: int,
                  duration_s: float) -> tuple[float, str]:
    """(control step s, why): ``given``, else 5 min (10 min on large networks), lengthened
    where the network model would not fit the memory (:func:`_step_that_fits`)."""
    if given:
        return float(given), "as asked."
    dt = LARGE_CONTROL_STEP_S if large else 300.0
    why = (f"the default for networks over {LARGE_JUNCTIONS} junctions (identification and QP "
           "cost grow with the steps)." if large else "the thesis benchmark's.")
    return _step_that_fits(net, boosters, duration_s, dt, why)


def _step_that_fits(net: Network, boosters: int, duration_s: float, dt: float, why: str
                    ) -> tuple[float, str]:
    """The control step, lengthened (x2, up to 1 h) until the path kernel of a run with a
    LARGE_HORIZON_S look-ahead fits the memory a run may use
    (:func:`dwqc_cli.config.limits.kernel_bytes`), with the reason."""
    from dwqc_cli.config.limits import kernel_bytes, memory_limit
    limit = memory_limit()
    if not limit:
        return dt, why
    first = dt

    def need(step: float) -> float:
        return kernel_bytes(net.n_nodes, boosters, int((duration_s + LARGE_HORIZON_S) / step))
    while need(dt) > 0.8 * limit and dt * 2 <= 3600.0 and duration_s % (dt * 2) == 0:
        dt *= 2
    if dt == first:
        return dt, why
    return dt, (f"lengthened from {duration_text(first)} so that the network model of "
                f"{net.n_nodes} nodes x {boosters} boosters fits this machine's memory "
                f"(about {need(dt) / 2**30:.1f} GiB of the {limit / 2**30:.1f} GiB a run may "
                "use).")


def _fit_hydraulics(d: _Draft, data: dict, duration: float, hp: float) -> tuple[float, float]:
    """(duration, horizon) a run can have hydraulics for: the span is run in EPANET once and
    cut where the hydraulics stop (:func:`dwqc_cli.scenario_gen.timing.fit_span`), with a
    warning; a network that cannot run long enough is a ScenarioError with the reason."""
    stop = hydraulics_stop(Scenario.model_validate(data), d.net, duration + hp)
    if stop is None:
        return duration, hp
    try:
        duration, hp, what = fit_span(duration, hp, stop, d.dt)
    except ValueError as exc:
        raise ScenarioError(str(exc), file=str(d.inp), fix="check the .inp's hydraulics in "
                            "EPANET (pumps, tanks, demands) or pass a shorter --duration")
    data["time"] = {**data["time"], "duration": duration}
    d.warns.append(what)
    return duration, hp


def _break_template(d: _Draft, sc: Scenario, window: tuple[float, float]) -> list[str]:
    """The commented pipe break the scenario is ready for (:mod:`.faults`)."""
    from dwqc_cli.scenario_gen.faults import break_candidate, fault_comment
    zones = {b: [n for j, n in enumerate(d.mon) if n in d.held and int(d.best[j]) == i]
             for i, b in enumerate(d.chosen)}
    got = break_candidate(sc, d.net, zones, window)
    return fault_comment(got) if got else []


def _best_constant(d: _Draft, sc: Scenario, data: dict, band, controller: str) -> dict:
    """The best constant dosing as the boosters' initial values, with its notes and warnings,
    and u_max drawn in around it (``data['boosters']`` edited in place); returns the values."""
    from dwqc_cli.scenario_gen.baseline import best_constant_values
    bc = best_constant_values(sc, d.net, gains=d.mean.T)
    values = bc.values
    d.notes.append(f"Boosters start at the best constant dosing (held constant, it keeps "
                   f"the monitored nodes in band {bc.in_band:.1%} of the judged window): "
                   + ", ".join(f"{b} {v:g}" for b, v in values.items()) + " mg/L.")
    if bc.free_in_band >= 0.995:
        d.warns.append(f"with every booster adding nothing the network's own chlorine already "
                       f"holds the monitored nodes in band {bc.free_in_band:.1%} of the window: "
                       "no booster is needed here ("
                       + ("the best constant dosing is no dosing, every booster at 0, and the "
                          "yardstick's chlorine is 0" if not any(values.values()) else
                          "the best constant below holds more, at chlorine the band hardly "
                          "asks for") + "; --controller none runs the network as it is)")
    elif bc.in_band >= 0.995 and controller == "rfmpc":
        d.warns.append(f"the best constant dosing already holds the monitored nodes in band "
                       f"{bc.in_band:.1%} of the window: the MPC can at best tie it (the "
                       "report and kpis.json constant_dosing compare the two; "
                       "--controller constant writes the constant dosing instead)")
    for n, y in bc.free_mean_mg_L.items():
        if y > band[1]:
            d.warns.append(f"node {n}: the network's own chlorine there averages {y:.3f} "
                           f"mg/L with every booster off, above the band's high {band[1]:g}:"
                           f" boosters cannot bring it into band")
    for n, f in bc.per_node_in_band.items():
        if f < 0.5 and n not in d.not_held:
            d.not_held[n] = f"in band only {f:.2f} of the window at the best constant"
    at_top = [b for b in data["boosters"] if values[b["node"]] >= b["u_max"] - 1e-6]
    if at_top:
        d.warns.append("best constant dosing at the upper bound for " + ", ".join(
            f"{b['node']} ({b['u_max']:g} mg/L)" for b in at_top) + ": its far nodes want "
            "more than the bound allows (raise u_max only if such a level is acceptable "
            "next to the booster)")
    held = [j for j, n in enumerate(d.mon) if n in d.held]
    top = band[1] - min(DEFAULT_SAFETY_ZONE_MG_L, (band[1] - band[0]) / 4)
    for i, bb in enumerate(data["boosters"]):
        c = float(min(max(values[bb["node"]], 0.0), bb["u_max"]))
        bb["initial"] = c
        bb["u_max"] = float(min(bb["u_max"], max(band[1], np.ceil(
            max(REGIME_FACTOR * c, c + REGIME_MARGIN_MG_L) * 20 - 1e-9) / 20)))
        # a set-point above high / g puts a held node fed at mean gain g above the band
        # (whatever else reaches it only adds): never useful, and what a tank stores then
        # comes back above the band later (Jilin: 0.946 -> 1.000 in band with the cap). Only
        # the nodes this booster holds: behind another SETPOINT booster its water is masked
        # (BWSN-1: 26 reaches 116 at 0.69 through 115, which resets it)
        # ... and where the best constant already puts that node inside the MPC's safety zone
        # (c g above high less the zone) there is no room above the constant: any more only
        # far nodes ask for, traded against a node at the band's edge that the model's error
        # puts over (Extended_Hanoi: best constants 0.3975-0.4 mg/L, rfmpc 0.970 against the
        # constant's 1.000 with booster 20 allowed up to high / g; capped at its constant,
        # 1.000)
        g = max((float(d.mean[i, j]) for j in held if int(d.best[j]) == i), default=0.0)
        bb["u_max"] = near_node_cap(bb["u_max"], c, g, band[1], top, bb["type"])
    d.notes.append(f"Booster u_max then lowered to at most {REGIME_FACTOR:g} x its best "
                   f"constant dosing (or that plus {REGIME_MARGIN_MG_L:g} mg/L, whichever is "
                   f"more), so the controller and the test runs that build its model stay "
                   f"near the dosing that works, and to at most the set-point that puts its "
                   f"most strongly fed monitored node at the band's high (more only pushes "
                   f"that node above the band), or to the best constant where that already "
                   f"puts the node above {top:g} mg/L, inside the controller's safety zone "
                   f"(no room above it): "
                   + ", ".join(f"{bb['node']} {bb['u_max']:g}" for bb in data["boosters"])
                   + " mg/L.")
    return values


def near_node_cap(u_max: float, c: float, g: float, high: float, top: float,
                  booster_type: str = "SETPOINT") -> float:
    """A booster's u_max drawn in for the held node it feeds most strongly.

    Parameters
    ----------
    u_max, c : float
        The booster's bound so far and its best constant dose, mg/L.
    g : float
        Mean gain from the booster to its most strongly fed held node (0: none).
    high, top : float
        The band's high and the top of the controller's tightened band (high less the
        safety zone), mg/L.
    booster_type : str
        SETPOINT boosters only get the no-room cap (a FLOWPACED dose adds to its inflow).

    Returns
    -------
    float
        ``c`` where ``g c`` already exceeds ``top`` (the constant puts the node inside the
        safety zone: no room above it); else at most the 5e-3-rounded set-point ``high / g``
        that puts the node at the band's high, never below ``c``; else ``u_max``.
    """
    if booster_type == "SETPOINT" and g * c > top:
        return float(min(u_max, c))
    if g > high / max(u_max, 1e-9):
        return float(max(c, np.ceil(high / g * 200 - 1e-9) / 200))
    return float(u_max)


def _yaml_text(d: _Draft, data: dict, out, k: int, m: int, values: dict) -> str:
    out_dir = Path(out).resolve().parent if out is not None else Path.cwd()
    data = clock_units(data)
    data["network"] = os.path.relpath(d.inp, out_dir)
    # inside the checkout the schema sits in, a relative path (it moves with the tree); from
    # anywhere else the schema's own path (a relative one climbing out of the user's
    # directories into dwqc's reads as a mistake)
    root = _schema().parent.parent
    inside = out_dir == root or root in out_dir.parents
    ref = os.path.relpath(_schema(), out_dir) if inside else str(_schema())
    lines = [f"# yaml-language-server: $schema={ref}",
             f"# Generated by 'dwqc scenario new --inp {d.inp.name} --boosters {k} "
             f"--monitored {m}'. Decisions and reasons:"]
    lines += [f"# - {x}" for x in d.notes]
    held = len(d.mon) - len(d.not_held)
    lines.append(f"# Monitored: {held} of {len(d.mon)} held by the boosters (enough of a "
                 f"booster's chlorine arrives there, soon enough).")
    lines += [f"#   not held: {n}: {w}" for n, w in d.not_held.items()]
    lines += [f"# WARNING: {w}" for w in d.warns]
    lines.append("# Constant baseline (best constant dosing): controller: {type: constant, "
                 "values: {" + ", ".join(f"'{b}': {v:g}" for b, v in values.items()) + "}}")
    lines += d.fault
    return "\n".join(lines) + "\n" + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)


def _check_counts(boosters: int, monitored: int, junctions: list, net: Network,
                  duration_h: float, inp: Path) -> None:
    if boosters < 1 or monitored < 1:
        raise ScenarioError(f"--boosters {boosters} --monitored {monitored}: both must be >= 1",
                            fix="give positive counts")
    if boosters + monitored > len(junctions):
        raise ScenarioError(f"{boosters} boosters + {monitored} monitored nodes exceed the "
                            f"{len(junctions)} junctions", file=str(inp),
                            fix="ask for fewer boosters or monitored nodes")
    if net.duration_s <= 0 and duration_h <= 0:
        raise ScenarioError("no duration", file=str(inp), fix="give --duration")

def _schema() -> Path:
    return Path(__file__).resolve().parent.parent.parent / "schemas" / "scenario.schema.json"
