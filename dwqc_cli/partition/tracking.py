"""The tracking grid shared by both forward-tracking routes (the full path kernel,
:mod:`.kernel`, and the per-booster reach, :mod:`.reach`): booster specs, masking nodes, the
tracking step tau (a divisor of the control step), interpolated entry edges and the checked
set-up (:class:`TrackingSetup`) each route starts from."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dwqc_cli.config.models import Booster, Quality
from dwqc_cli.errors import NetworkError, ScenarioError
from dwqc_cli.hydraulics import OperationalState
from dwqc_cli.partition.transport import link_transport, reaction_coefficients
from dwqc_cli.plant import Network


def booster_specs(network: Network, boosters: Sequence[str | Booster],
                  types: Sequence[str] | None = None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Booster ids and types (SETPOINT default) from ids or scenario :class:`Booster` models."""
    ids, tps = [], []
    for k, b in enumerate(boosters):
        if isinstance(b, Booster):
            ids.append(b.node)
            tps.append(b.type)
        else:
            ids.append(str(b))
            tps.append(types[k] if types is not None else "SETPOINT")
    for nid in ids:
        if not network.has_node(nid):
            raise ScenarioError(f"booster '{nid}' is not a node of {network.path.name}",
                                fix="use a junction or tank id from the .inp")
        if network.node_type(nid) == "reservoir":
            raise ScenarioError(f"booster '{nid}' is a reservoir", fix="use a junction or tank")
    return tuple(ids), tuple(tps)


def masking_nodes(network: Network, boosters: Sequence[str], quality: Quality | None) -> set[str]:
    """Non-booster nodes with a SETPOINT source (the .inp's or the scenario quality's): they
    reset what passes them, so no booster upstream reaches past them."""
    out = {n for n, (t, strength, pat) in network.sources.items() if t == "SETPOINT"}
    if quality is not None and quality.sources:
        for s in quality.sources:
            if s.type == "SETPOINT":
                out.add(s.node)
            else:
                out.discard(s.node)
    return out - set(boosters)


def choose_tau(dt: float, tau_s: float | None) -> tuple[float, int]:
    if tau_s is None:
        tau_s = dt / 5.0
    ratio = max(1, int(round(dt / tau_s)))
    return dt / ratio, ratio


def interpolated_edges(r: np.ndarray, s_t: np.ndarray, tau: float, j_end: np.ndarray,
                       w: np.ndarray, s_node: np.ndarray, e: np.ndarray):
    """Edges for water that entered a link from a plain node, a tank or a FLOWPACED/MASS node
    (roles 0, 2, 3): the entry time s_t (s) falls between two tracking levels, so the weight
    w is split linearly between them (none on a level at or after the exit level j_end).
    Returns (level, weight, exit level, source node, target) arrays, zero weights dropped."""
    it = (r == 0) | (r == 2) | (r == 3)
    f = s_t[it] / tau
    jt = j_end[it]
    lo = np.minimum(np.floor(f + 1e-9).astype(np.int64), jt)
    th = np.clip(f - lo, 0.0, 1.0)
    th = np.where(lo == jt, 0.0, th)
    lev = np.concatenate([lo, lo + 1])
    wt = np.concatenate([w[it] * (1 - th), w[it] * th])
    jt2 = np.concatenate([jt, jt])
    nd = np.concatenate([s_node[it], s_node[it]])
    tg = np.concatenate([e[it], e[it]])
    keep = wt > 0
    return lev[keep], wt[keep], jt2[keep], nd[keep], tg[keep]


@dataclass(frozen=True)
class TrackingSetup:
    """What both tracking routes (the full kernel, :func:`~dwqc_cli.partition.reach.reach`)
    start from: control step dt (s), n_steps, booster ids and types, target ids, the quality
    set-up, tracking step tau (s) and dt/tau, pipe transport, tank bulk rates, masking nodes."""

    dt: float
    n_steps: int
    ids: tuple
    tps: tuple
    targets: tuple
    quality: Quality | None
    tau: float
    ratio: int
    transport: object
    tank_kb: np.ndarray
    masked: object


def upstream_links(network: Network, state: OperationalState, seeds: Sequence[str]
                   ) -> np.ndarray:
    """(n_links,) bool: the links whose water can reach a ``seeds`` node at some time.

    A node is upstream when a path of links leads from it to a seed, each link taken in a
    direction it flows at some hydraulic step of ``state`` (open, not isolated); a link is
    marked when both its ends are upstream. Every link that carries water into an upstream
    node at any time is marked (its source end is then upstream too), so tracking only the
    marked links changes nothing at the seeds."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order
    rec = state.record
    q = rec.flow * (rec.status > 0)
    a, b = network.link_nodes[:, 0], network.link_nodes[:, 1]
    if state.isolated is not None:
        q = np.where(state.isolated[:, a] | state.isolated[:, b], 0.0, q)
    fwd, bwd = (q > 0).any(axis=0), (q < 0).any(axis=0)
    n = network.n_nodes
    rev = csr_matrix((np.ones(int(fwd.sum() + bwd.sum())),
                      (np.concatenate([b[fwd], a[bwd]]), np.concatenate([a[fwd], b[bwd]]))),
                     shape=(n, n))
    up = np.zeros(n, dtype=bool)
    for sid in seeds:
        i = network.node_index(str(sid))
        if not up[i]:
            up[breadth_first_order(rev, i, directed=True, return_predecessors=False)] = True
    return up[a] & up[b]


def tracking_setup(network: Network, state: OperationalState, boosters, targets,
                   control_step_s: float | None, n_steps: int | None, tau_s: float | None,
                   booster_types, quality: Quality | None, *,
                   upstream_only: bool = False) -> TrackingSetup:
    """Check the arguments of a tracking route and prepare its shared inputs.
    ``upstream_only``: track only the links whose water can reach a target or a booster
    (:func:`upstream_links`; for routes that read those nodes alone)."""
    if not state.ok:
        raise NetworkError(f"state '{state.name}' has no hydraulics: {state.error}",
                           fix="drop the fault combination or correct the network")
    dt = float(control_step_s or state.control_step_s)
    horizon = state.record.times[-1] + state.record.durations[-1]
    if n_steps is None:
        n_steps = int(np.floor(horizon / dt + 1e-9))
    if n_steps * dt > horizon + 1e-6:
        raise ScenarioError(f"{n_steps} control steps of {dt:g} s reach past the state's "
                            f"hydraulics ({horizon:g} s)",
                            fix="ask operational_states for a longer duration_s")
    ids, tps = booster_specs(network, boosters, booster_types)
    for t in targets:
        if not network.has_node(str(t)):
            raise ScenarioError(f"monitored node '{t}' is not a node of {network.path.name}",
                                fix="use a node id from the .inp")
    targets = tuple(str(t) for t in targets)
    q = quality if quality is not None else state.quality
    tau, ratio = choose_tau(dt, tau_s)
    links = upstream_links(network, state, targets + ids) if upstream_only else None
    tr = link_transport(network, state, tau, n_steps * dt, q, links=links)
    _, _, tank_kb = reaction_coefficients(network, q)
    masked = masking_nodes(network, ids, q)
    return TrackingSetup(dt=dt, n_steps=n_steps, ids=tuple(ids), tps=tuple(tps), targets=targets,
                         quality=q, tau=tau, ratio=ratio, transport=tr, tank_kb=tank_kb,
                         masked=masked)
