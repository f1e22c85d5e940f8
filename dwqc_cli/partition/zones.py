"""Controllability, zones, regions, critical pipes and zone states (thesis 2.3.2, 3.4.1.1, 3.6).

Definitions (defaults in :class:`Thresholds`, chosen so the benchmark reproduces the thesis):

* booster b **controls** monitored node n in a state when the gain g_bn(m) — the share of n's
  chlorine at control time t_m that a constant unit injection at b supplies, decay included —
  is >= ``min_impact`` (0.03) for at least ``min_share`` (50 %) of the control times in the
  analysis window (the scenario's evaluation window, default [6 h, 30 h]). The **delay range**
  of a controlled pair is the smallest and largest delay (control steps, shown in minutes) of
  an arrival with coefficient >= ``delay_min_coef`` (1e-3) at an output step in the window.
  Both come from the per-booster reach route (:mod:`.reach`) by default, or from the full path
  kernel (``method="kernel"``); they agree on the benchmark (the reach route's delay range can
  only be narrower at its tail, see :mod:`.reach`).
* the **zone** of b is b with the nodes it controls; nodes in several zones are the coupling
  that distributed MPC coordinates; **regions** are connected groups of zones (zones linked by
  a shared node).
* **uncontrolled**: monitored nodes no booster controls in the state.
* **critical pipe** of booster b: a link whose loss (the link is a bridge of the network graph)
  leaves b, or every node of b's normal zone, without a path to any reservoir or tank. Found in
  linear time (bridges of the graph with a super-source joined to every reservoir and tank, cut
  sides as spanning-tree intervals), no hydraulic run per link. Approximation: it is the
  topological part only — a loss the hydraulics re-route around is not critical here (the
  thesis' pipe 17 for booster 10: the zone is *disturbed*, not lost), and a loss after which
  water still arrives but too little or too late to control is not detected either (that needs
  the fault's own state: ``partition`` of a scenario with that fault).
* **zone state** of b's normal zone in a state: ``normal`` when b still controls exactly its
  normal nodes; ``disturbed`` when that changed but every node of the normal zone is still
  controlled by some booster; ``emergency`` when some node of the zone is controlled by none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dwqc_cli.hydraulics import OperationalState
from dwqc_cli.partition.kernel import PathKernel
from dwqc_cli.plant import Network


@dataclass(frozen=True)
class Thresholds:
    """When a booster counts as controlling a node (see module docstring)."""

    min_impact: float = 0.03
    min_share: float = 0.5
    delay_min_coef: float = 1e-3   # entries below this are ignored for delay/impact ranges


@dataclass(frozen=True, eq=False)
class StatePartition:
    """Partition of one operational state. Delays in minutes, impacts dimensionless."""

    name: str
    active_faults: tuple[str, ...]
    controls: dict[str, list[str]]                       # booster -> controlled nodes
    delay_min: dict[str, dict[str, tuple[float, float]]]  # booster -> node -> (min, max) min
    impact: dict[str, dict[str, tuple[float, float]]]     # booster -> node -> (min, max) gain
    share: dict[str, dict[str, float]]                    # booster -> node -> share of window
    zones: list[dict]
    regions: list[list[str]]
    uncontrolled: list[str]
    critical_pipes: list[dict]
    zone_state: dict[str, str]
    disconnected: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    kernel: PathKernel | None = None
    method: str = "kernel"                                # how controllability was computed

    def to_json(self) -> dict:
        return {
            "name": self.name, "active_faults": list(self.active_faults),
            "error": self.error,
            "boosters": {b: {"controls": self.controls.get(b, []),
                             "delay_min": {n: list(v) for n, v in self.delay_min.get(b, {}).items()},
                             "impact": {n: list(v) for n, v in self.impact.get(b, {}).items()}}
                         for b in self.controls},
            "zones": self.zones, "regions": self.regions, "uncontrolled": self.uncontrolled,
            "critical_pipes": self.critical_pipes, "zone_state": self.zone_state,
            "disconnected": self.disconnected, "warnings": self.warnings[:20],
        }


def delay_arrays(kernel) -> tuple[np.ndarray, np.ndarray]:
    """(d_min, d_max) per (booster, target, output step m) in control steps, NaN where nothing
    >= the threshold arrives: from a :class:`PathKernel` (entries >= ``meta['min_coef']``,
    default 1e-3) or a :class:`~dwqc_cli.partition.reach.Reach` (tracked arrivals)."""
    if hasattr(kernel, "delays"):
        return kernel.delays()
    shape = (len(kernel.boosters), len(kernel.targets), kernel.n_steps + 1)
    t = kernel.terms
    sel = t.coef >= kernel.meta.get("min_coef", Thresholds.delay_min_coef)
    b, n, m, d = t.b[sel], t.row[sel], np.minimum(t.out_step[sel], kernel.n_steps), t.d[sel]
    dmin = np.full(shape, np.inf)
    dmax = np.full(shape, -np.inf)
    np.minimum.at(dmin, (b, n, m), d)
    np.maximum.at(dmax, (b, n, m), d)
    return np.where(np.isfinite(dmin), dmin, np.nan), np.where(np.isfinite(dmax), dmax, np.nan)


def controllability(kernel, window_steps: tuple[int, int],
                    th: Thresholds = Thresholds()) -> tuple[dict, dict, dict, dict]:
    """(controls, delay ranges (min), impact ranges, shares) over output steps [m0, m1), from
    a :class:`PathKernel` or a :class:`~dwqc_cli.partition.reach.Reach` (same answers on the
    benchmark; the reach route is the one that scales)."""
    g = kernel.gain_matrix()
    m0, m1 = window_steps
    m1 = min(m1, g.shape[2])
    gw = g[:, :, m0:m1]
    share = (gw >= th.min_impact).mean(axis=2) if gw.shape[2] else np.zeros(g.shape[:2])
    if hasattr(kernel, "delays"):
        dmin, dmax = kernel.delays()
    else:
        if "min_coef" not in kernel.meta:
            kernel.meta["min_coef"] = th.delay_min_coef
        dmin, dmax = delay_arrays(kernel)
    dmin, dmax = dmin[:, :, m0:m1], dmax[:, :, m0:m1]
    anyd = np.isfinite(dmin).any(axis=2)
    lo = np.where(np.isfinite(dmin), dmin, np.inf).min(axis=2, initial=np.inf)
    hi = np.where(np.isfinite(dmax), dmax, -np.inf).max(axis=2, initial=-np.inf)
    # arrival tracking may keep a node's latest significant component where the earliest
    # faded below its threshold at every step (no d_max): the range is then d_min alone
    hi = np.where(np.isfinite(hi), hi, lo)
    over = gw >= th.min_impact
    imin = np.where(over, gw, np.inf).min(axis=2, initial=np.inf)
    imax = np.where(over, gw, -np.inf).max(axis=2, initial=-np.inf)
    controls: dict[str, list[str]] = {}
    delays: dict[str, dict[str, tuple[float, float]]] = {}
    impacts: dict[str, dict[str, tuple[float, float]]] = {}
    shares: dict[str, dict[str, float]] = {}
    dt_min = kernel.control_step_s / 60.0
    for b, bid in enumerate(kernel.boosters):
        controls[bid] = [kernel.targets[n] for n in np.flatnonzero(share[b] >= th.min_share)]
        delays[bid] = {}
        impacts[bid] = {}
        shares[bid] = {}
        for n in np.flatnonzero(share[b] > 0):
            nid = kernel.targets[n]
            shares[bid][nid] = round(float(share[b, n]), 4)
            if anyd[b, n]:
                delays[bid][nid] = (float(lo[b, n] * dt_min), float(hi[b, n] * dt_min))
                impacts[bid][nid] = (round(float(imin[b, n]), 4), round(float(imax[b, n]), 4))
    return controls, delays, impacts, shares


def zones_and_regions(controls: dict[str, list[str]]) -> tuple[list[dict], list[list[str]]]:
    """Zones (booster + nodes, with the nodes shared with other zones) and regions."""
    import networkx as nx   # here, not at import: reading a cached partition needs no graph

    owners: dict[str, list[str]] = {}
    for b, nodes in controls.items():
        for n in nodes:
            owners.setdefault(n, []).append(b)
    zones = []
    for b, nodes in controls.items():
        if not nodes:
            continue
        shared = sorted({n for n in nodes if len(owners[n]) > 1}, key=_idkey)
        zones.append({"booster": b, "nodes": sorted(nodes, key=_idkey), "shared": shared})
    g = nx.Graph()
    for z in zones:
        g.add_node(z["booster"])
    for n, bs in owners.items():
        for a in bs[1:]:
            g.add_edge(bs[0], a)
    regions = sorted((sorted(c, key=_idkey) for c in nx.connected_components(g)),
                     key=lambda c: _idkey(c[0]))
    return zones, regions


def _idkey(s: str):
    return (0, int(s), "") if s.isdigit() else (1, 0, s)


def _tree_intervals(pred: np.ndarray, root: int) -> tuple[np.ndarray, np.ndarray]:
    """Preorder position and subtree size of every node of a rooted tree given by ``pred``
    (-9999 / negative for the root and unreached nodes); unreached nodes get position -1."""
    n = pred.size
    kids = [[] for _ in range(n)]
    for v in np.flatnonzero(pred >= 0):
        kids[pred[v]].append(int(v))
    pos = np.full(n, -1, dtype=np.int64)
    size = np.ones(n, dtype=np.int64)
    order = []
    stack = [root]
    while stack:
        v = stack.pop()
        pos[v] = len(order)
        order.append(v)
        stack.extend(reversed(kids[v]))
    for v in reversed(order):
        if pred[v] >= 0:
            size[pred[v]] += size[v]
    return pos, size


def critical_links(network: Network, boosters: list[str], normal_zones: dict[str, list[str]],
                   closed: set[str] = frozenset()) -> list[dict]:
    """Links whose loss leaves booster b (or every node of its normal zone) without a path to a
    reservoir or tank (see module docstring); ``closed`` links are taken out first.

    Linear time, no hydraulic run per link: with a super-source S joined to every reservoir
    and tank, such links are exactly the bridges of the network graph + S, and the nodes a
    bridge cuts off are the subtree below it in a spanning tree rooted at S (a preorder
    interval). This is the topological part of criticality: a loss the hydraulics re-route
    around (the zone still gets water, from another direction) is not listed — that shows as a
    *disturbed* zone of the fault's own state."""
    import networkx as nx

    n = network.n_nodes
    s_node = n
    g = nx.Graph()
    g.add_nodes_from(range(n + 1))
    mult: dict[tuple[int, int], list[int]] = {}
    for j, (a, b) in enumerate(network.link_nodes):
        if network.link_ids[j] in closed or network.initial_status[j] == 0 and \
                network.link_types[j] == "pipe":
            continue
        a, b = int(a), int(b)
        if a == b:
            continue
        mult.setdefault((min(a, b), max(a, b)), []).append(j)
        g.add_edge(a, b)
    sources = [i for i, t in enumerate(network.node_types) if t in ("reservoir", "tank")]
    g.add_edges_from((s_node, i) for i in sources)
    bridges = [(a, b) for a, b in nx.bridges(g, root=s_node)
               if s_node not in (a, b) and len(mult[(min(a, b), max(a, b))]) == 1]
    if not bridges:
        return []
    pred = np.full(n + 1, -1, dtype=np.int64)
    for v, u in nx.bfs_predecessors(g, s_node):
        pred[v] = u
    pos, size = _tree_intervals(pred, s_node)
    bidx = {bid: network.node_index(bid) for bid in boosters}
    zone_idx = {bid: np.array([network.node_index(x) for x in normal_zones.get(bid, [])],
                              dtype=np.int64) for bid in boosters}
    out: dict[str, dict] = {}
    for a, b in bridges:
        c = a if pred[a] == b else b          # the child side: cut off from S
        lo, hi = pos[c], pos[c] + size[c]
        inside = lambda i: lo <= pos[i] < hi   # noqa: E731
        hit = [bid for bid in boosters if inside(bidx[bid]) or
               (zone_idx[bid].size and np.all((pos[zone_idx[bid]] >= lo)
                                              & (pos[zone_idx[bid]] < hi)))]
        if not hit:
            continue
        j = mult[(min(a, b), max(a, b))][0]
        cut = np.flatnonzero((pos >= lo) & (pos < hi))
        lid = network.link_ids[j]
        out[lid] = {"link": lid, "boosters": hit,
                    "nodes_cut_off": sorted((network.node_ids[i] for i in cut if i < n),
                                            key=_idkey)}
    return sorted(out.values(), key=lambda e: _idkey(e["link"]))


def zone_states(normal: dict[str, list[str]], controls: dict[str, list[str]]) -> dict[str, str]:
    covered = {n for nodes in controls.values() for n in nodes}
    out = {}
    for b, nodes in normal.items():
        if not nodes:
            continue
        if sorted(controls.get(b, [])) == sorted(nodes):
            out[b] = "normal"
        elif all(n in covered for n in nodes):
            out[b] = "disturbed"
        else:
            out[b] = "emergency"
    return out


def faulted_links(state: OperationalState) -> set[str]:
    """Links a state's faults take out of service (breaks, valves stuck closed, failed pumps)."""
    out = set()
    for f in state.faults:
        if f.type == "pipe_break" or f.type == "pump_failure":
            out.add(f.link)
        elif f.type == "valve_fault" and getattr(f, "status", None) == "closed":
            out.add(f.link)
    return out


@dataclass(frozen=True, eq=False)
class PartitionResult:
    """Partition of every state of a scenario (``states[0]`` is the normal state)."""

    scenario: str
    network: Network
    boosters: tuple[str, ...]
    monitored: tuple[str, ...]
    states: list[StatePartition]
    window_s: tuple[float, float]
    thresholds: Thresholds
    proposed_boosters: list[str] = field(default_factory=list)

    def state(self, name: str) -> StatePartition:
        for s in self.states:
            if s.name == name:
                return s
        raise KeyError(name)

    def to_json(self) -> dict:
        out = {"scenario": self.scenario, "network": str(self.network.path),
               "boosters": list(self.boosters), "monitored": list(self.monitored),
               "window_h": [self.window_s[0] / 3600, self.window_s[1] / 3600],
               "thresholds": {"min_impact": self.thresholds.min_impact,
                              "min_share": self.thresholds.min_share},
               "states": [s.to_json() for s in self.states]}
        if self.proposed_boosters:
            out["proposed_boosters"] = self.proposed_boosters
        return out
