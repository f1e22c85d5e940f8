"""Controllability, zones, regions, critical pipes and zone states (thesis 2.3.2, 3.4.1.1, 3.6).

Definitions (defaults in :class:`Thresholds`, chosen so the benchmark reproduces the thesis):

* booster b **controls** monitored node n in a state when the gain g_bn(m) — the share of n's
  chlorine at control time t_m that a constant unit injection at b supplies, decay included —
  is >= ``min_impact`` (0.03) for at least ``min_share`` (50 %) of the control times in the
  analysis window (the scenario's evaluation window, default [6 h, 30 h]).
* the **zone** of b is b with the nodes it controls; nodes in several zones are the coupling
  that distributed MPC coordinates; **regions** are connected groups of zones (zones linked by
  a shared node).
* **uncontrolled**: monitored nodes no booster controls in the state.
* **critical pipe** of booster b: a link whose loss (the link is a bridge of the network graph)
  leaves b, or every node of b's normal zone, without a path to any reservoir or tank.
* **zone state** of b's normal zone in a state: ``normal`` when b still controls exactly its
  normal nodes; ``disturbed`` when that changed but every node of the normal zone is still
  controlled by some booster; ``emergency`` when some node of the zone is controlled by none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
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
    with np.errstate(all="ignore"):
        anyd = np.isfinite(dmin).any(axis=2)
        lo = np.where(anyd, np.nanmin(np.where(anyd[:, :, None], dmin, 0), axis=2), np.nan)
        hi = np.where(anyd, np.nanmax(np.where(anyd[:, :, None], dmax, 0), axis=2), np.nan)
        big = np.where(gw >= th.min_impact, gw, np.nan)
        has = (gw >= th.min_impact).any(axis=2)
        imin = np.nanmin(np.where(has[:, :, None], big, 0), axis=2)
        imax = np.nanmax(np.where(has[:, :, None], big, 0), axis=2)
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


def critical_links(network: Network, boosters: list[str], normal_zones: dict[str, list[str]],
                   closed: set[str] = frozenset()) -> list[dict]:
    """Links whose loss leaves booster b (or every node of its normal zone) without a path to a
    reservoir or tank (see module docstring); ``closed`` links are taken out first."""
    g = nx.MultiGraph()
    g.add_nodes_from(range(network.n_nodes))
    for j, (a, b) in enumerate(network.link_nodes):
        if network.link_ids[j] in closed or network.initial_status[j] == 0 and \
                network.link_types[j] == "pipe":
            continue
        g.add_edge(int(a), int(b), key=j)
    sources = {i for i, t in enumerate(network.node_types) if t in ("reservoir", "tank")}
    simple = nx.Graph(g)
    # bridges of the multigraph: bridges of the simple graph that are single edges
    out: dict[str, dict] = {}
    fed = set()
    for comp in nx.connected_components(simple):
        if comp & sources:
            fed |= comp
    for a, b in nx.bridges(simple):
        if g.number_of_edges(a, b) > 1 or a not in fed:
            continue
        j = next(iter(g[a][b]))
        h = simple.copy()
        h.remove_edge(a, b)
        comp = nx.node_connected_component(h, a)
        cut = comp if not (comp & sources) else nx.node_connected_component(h, b)
        if cut & sources:
            continue
        for bid in boosters:
            bi = network.node_index(bid)
            zone_nodes = [network.node_index(n) for n in normal_zones.get(bid, [])]
            if bi in cut or (zone_nodes and all(z in cut for z in zone_nodes)):
                lid = network.link_ids[j]
                entry = out.setdefault(lid, {"link": lid, "boosters": [], "nodes_cut_off": sorted(
                    (network.node_ids[i] for i in cut), key=_idkey)})
                entry["boosters"].append(bid)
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
