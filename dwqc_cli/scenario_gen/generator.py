"""The scenario generator (see the package docstring for the rules and defaults)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path

from dwqc_cli.config import Scenario
from dwqc_cli.config.checks import check_scenario
from dwqc_cli.errors import ScenarioError
from dwqc_cli.plant import Network, read_network

DEFAULT_BULK_PER_DAY = -0.5
DEFAULT_WALL_M_PER_DAY = -0.05
DEFAULT_SOURCE_MG_L = 0.3
DEFAULT_INITIAL_MG_L = 0.3
MAX_BOOSTER_CANDIDATES = 300
# Large networks (more junctions than LARGE_JUNCTIONS): a 10 min control step and a 12 h
# prediction/control horizon. Identification's path kernel and the MPC QPs scale with the
# number of steps (run + Hp); 5 min / 24 h on L-Town (782 junctions) costs ~6 GB and ~60 s in
# the kernel alone, 10 min / 12 h ~1.3 GB and ~9 s (benchmarks/README.md, bench_networks.py).
LARGE_JUNCTIONS = 300
LARGE_CONTROL_STEP_S = 600.0
LARGE_HORIZON_S = 43200.0
M_TO_FT = 3.28084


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


def _adjacency(net: Network):
    a, b = net.link_nodes[:, 0], net.link_nodes[:, 1]
    n = net.n_nodes
    data = np.ones(2 * len(a), dtype=np.int8)
    return coo_matrix((data, (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()


def farthest_points(net: Network, pool: Sequence[int], k: int, seeds: Sequence[int] = ()) -> list[int]:
    """``k`` node indices of ``pool`` spread by farthest-point sampling on hop distance (one
    unweighted BFS per pick; unreachable nodes count as farthest). ``seeds`` start the
    distance field (e.g. boosters) without being picked."""
    pool = np.asarray(list(pool), dtype=np.int64)
    if k <= 0 or pool.size == 0:
        return []
    if k >= pool.size:
        return pool.tolist()
    adj = _adjacency(net)
    dist = np.full(net.n_nodes, np.inf)

    def relax(src: int) -> None:
        d = shortest_path(adj, unweighted=True, indices=src, directed=False)
        np.minimum(dist, d, out=dist)

    picked: list[int] = []
    for s in seeds:
        relax(int(s))
    if not seeds:  # start at the pool node farthest from the first one (a periphery node)
        d0 = shortest_path(adj, unweighted=True, indices=int(pool[0]), directed=False)[pool]
        first = int(pool[int(np.argmax(np.where(np.isfinite(d0), d0, -1)))])
        picked.append(first)
        relax(first)
    while len(picked) < k:
        d = dist[pool]
        d = np.where(np.isfinite(d), d, 1e9)
        d[np.isin(pool, picked)] = -1
        nxt = int(pool[int(np.argmax(d))])
        if d.max() < 0:
            break
        picked.append(nxt)
        relax(nxt)
    return picked


def _quality(net: Network) -> dict | None:
    if net.has_chlorine:
        return None
    wall = DEFAULT_WALL_M_PER_DAY * (1.0 if net.si else M_TO_FT)
    sources = [{"node": nid, "type": "CONCEN", "value": DEFAULT_SOURCE_MG_L}
               for nid, t in zip(net.node_ids, net.node_types) if t == "reservoir"]
    return {"bulk_coeff": DEFAULT_BULK_PER_DAY, "wall_coeff": round(wall, 6),
            "initial": DEFAULT_INITIAL_MG_L, "sources": sources}


def _cover(net: Network, sc: Scenario, boosters: list[str], pool: list[str]) -> np.ndarray:
    """(len(pool),) True where some booster controls the node (partition's thresholds)."""
    from dwqc_cli.config.checks import evaluation_window, resolved_duration
    from dwqc_cli.hydraulics import operational_states
    from dwqc_cli.partition import Thresholds, step_gains

    th = Thresholds()
    st = operational_states(sc, net)[0]
    dt = float(sc.time.control_step)
    g = step_gains(net, st, boosters, pool, control_step_s=dt, tau_s=dt / 2)
    w0, w1 = evaluation_window(sc, resolved_duration(sc, net))
    m0, m1 = int(round(w0 / dt)) - 1, int(round(w1 / dt))
    gw = g[:, :, max(m0, 0):m1]
    return ((gw >= th.min_impact).mean(axis=2) >= th.min_share).any(axis=0)


def new_scenario(inp: str | Path, boosters: int, monitored: int, *, out: str | Path | None = None,
                 controller: str = "rfmpc", mode: str | None = None, duration_h: float = 24.0,
                 band: tuple[float, float] = (0.2, 0.4), u_max: float = 1.0,
                 name: str | None = None, control_step_s: float | None = None,
                 horizon_s: float | None = None) -> GeneratedScenario:
    """Generate (not write) a scenario for ``inp`` with ``boosters`` boosters and ``monitored``
    monitored nodes. ``out`` is where the YAML will live (its ``network:`` is relative to it).
    ``control_step_s`` / ``horizon_s`` (RFMPC prediction and control horizon): default 300 s /
    the controller's own 24 h, or :data:`LARGE_CONTROL_STEP_S` / :data:`LARGE_HORIZON_S` on
    networks with more than :data:`LARGE_JUNCTIONS` junctions. ``mode`` (RFMPC): default
    centralized, decentralized on those large networks (regional QPs; on L-Town 4x faster
    closed loop than the centralized QP for the same time in band)."""
    from dwqc_cli.partition import select_boosters

    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    inp = Path(inp).resolve()
    net = read_network(inp)
    stages["read_network_s"] = time.perf_counter() - t0
    junctions = [i for i, t in enumerate(net.node_types) if t == "junction"]
    if boosters < 1 or monitored < 1:
        raise ScenarioError(f"--boosters {boosters} --monitored {monitored}: both must be >= 1",
                            fix="give positive counts")
    if boosters + monitored > len(junctions):
        raise ScenarioError(f"{boosters} boosters + {monitored} monitored nodes exceed the "
                            f"{len(junctions)} junctions", file=str(inp),
                            fix="ask for fewer boosters or monitored nodes")
    if net.duration_s <= 0 and duration_h <= 0:
        raise ScenarioError("no duration", file=str(inp), fix="give --duration")
    large = len(junctions) > LARGE_JUNCTIONS
    if control_step_s is None:
        control_step_s = LARGE_CONTROL_STEP_S if large else 300.0
    if horizon_s is None and large:
        horizon_s = LARGE_HORIZON_S
    if mode is None:
        mode = "decentralized" if large else "centralized"
    t1 = time.perf_counter()
    consumers = [i for i in junctions if net.base_demand[i] > 0] or junctions
    pool_idx = farthest_points(net, consumers, min(len(consumers), max(5 * monitored, 50)))
    pool = [net.node_ids[i] for i in pool_idx]
    stages["pool_s"] = time.perf_counter() - t1
    quality = _quality(net)
    base = {
        "name": name or inp.stem,
        "description": f"Generated by 'dwqc scenario new' for {inp.name}: {boosters} boosters, "
                       f"{monitored} monitored nodes.",
        "network": str(inp),
        "time": {"duration": duration_h * 3600.0, "control_step": float(control_step_s)},
        "band": {"low": band[0], "high": band[1]},
        "boosters": [],
        "monitored": [{"node": n} for n in pool],
        "controller": {"type": "none"},
    }
    if quality:
        base["quality"] = quality
    sc_pool = Scenario.model_validate(base)
    t2 = time.perf_counter()
    near_src = set()
    for a, b in net.link_nodes:
        for x, y in ((a, b), (b, a)):
            if net.node_types[x] in ("reservoir", "tank") and net.node_types[y] == "junction":
                near_src.add(int(y))
    spread = farthest_points(net, junctions, min(len(junctions), MAX_BOOSTER_CANDIDATES))
    cand = [net.node_ids[i] for i in dict.fromkeys([*sorted(near_src), *spread])]
    chosen = select_boosters(sc_pool, boosters, net, candidates=cand)
    stages["select_boosters_s"] = time.perf_counter() - t2
    if len(chosen) < boosters:  # coverage saturated: spread the rest away from the chosen ones
        rest = [i for i in junctions if net.node_ids[i] not in chosen and net.node_ids[i] not in pool]
        chosen += [net.node_ids[i] for i in farthest_points(
            net, rest, boosters - len(chosen), seeds=[net.node_index(c) for c in chosen])]
    t3 = time.perf_counter()
    pool_left = [p for p in pool if p not in chosen]
    covered = _cover(net, sc_pool, chosen, pool_left)
    ok = [net.node_index(p) for p, c in zip(pool_left, covered) if c]
    seeds = [net.node_index(c) for c in chosen]
    mon_idx = farthest_points(net, ok, min(monitored, len(ok)), seeds=seeds)
    if len(mon_idx) < monitored:
        rest = [net.node_index(p) for p, c in zip(pool_left, covered) if not c]
        mon_idx += farthest_points(net, rest, monitored - len(mon_idx), seeds=seeds + mon_idx)
    mon = [net.node_ids[i] for i in mon_idx]
    controlled = [net.node_ids[i] for i in mon_idx if i in set(ok)]
    stages["monitored_s"] = time.perf_counter() - t3
    ctrl: dict = {"type": controller}
    if controller == "rfmpc":
        ctrl.update({"mode": mode})
        if horizon_s is not None:
            ctrl.update({"prediction_horizon": float(horizon_s),
                         "control_horizon": float(horizon_s)})
    data = dict(base)
    data["boosters"] = [{"node": b, "type": "SETPOINT", "u_min": 0.0, "u_max": u_max,
                         "initial": round((band[0] + band[1]) / 2, 6)} for b in chosen]
    data["monitored"] = mon
    data["controller"] = ctrl
    sc = Scenario.model_validate(data)
    problems = check_scenario(sc, net, str(inp))
    if problems:
        raise ScenarioError(problems[0], problems=problems)
    out_dir = Path(out).resolve().parent if out is not None else Path.cwd()
    data["network"] = os.path.relpath(inp, out_dir)
    header = (f"# yaml-language-server: $schema={os.path.relpath(_schema(), out_dir)}\n"
              f"# Generated by 'dwqc scenario new --inp {inp.name} --boosters {boosters} "
              f"--monitored {monitored}'.\n"
              f"# Boosters: greedy coverage of monitored candidates (partition.select_boosters).\n"
              f"# Monitored: {len(controlled)} of {len(mon)} controlled by the boosters.\n"
              + (f"# Large network ({len(junctions)} junctions): control step "
                 f"{control_step_s:g} s, RFMPC horizon {horizon_s / 3600:g} h, {mode} "
                 f"(identification and QP cost grow with the steps).\n" if large and controller == "rfmpc" else "")
              + ("# Chlorine: the .inp had none; documented defaults (dwqc_cli.scenario_gen).\n"
                 if quality else ""))
    text = header + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    stages["total_s"] = time.perf_counter() - t0
    return GeneratedScenario(scenario=sc, yaml_text=text, boosters=chosen, monitored=mon,
                             controlled=controlled, chlorine_added=quality is not None,
                             stages_s=stages)


def _schema() -> Path:
    return Path(__file__).resolve().parent.parent.parent / "schemas" / "scenario.schema.json"
