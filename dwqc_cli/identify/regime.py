"""The plant's effective chlorine set-up and the operating regime the MPC will keep.

    effective_sources(scenario, net)      -> {node: (type, mg/L)} the plant really runs
    effective_source_max(scenario, net)   -> mg/L, the highest uncontrolled chlorine entering
    mean_gains(terms, n_rows, n_boosters) -> (N, B) mean summed booster -> node coefficient
    operating_levels(scenario, gains, src)-> (B,) mg/L that put the nodes mid-band

The scenario's ``quality:`` section is applied on top of the .inp by the plant
(:func:`dwqc_cli.plant.epanet_plant.apply_quality`): a listed source replaces the .inp's source
at that node (constant, pattern cleared), ``initial`` replaces the .inp's initial quality (a
reservoir without a source keeps that quality for the whole run). Boosters are driven by the
controller, so their .inp sources never count. .inp source patterns are not read (the strength
is used as is).
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.plant import Network


def effective_initial(scenario: Scenario, net: Network) -> np.ndarray:
    """(n_nodes,) initial quality in mg/L as the plant sets it."""
    q = np.array(net.initial_quality, dtype=float)
    qual = scenario.quality
    if qual is not None:
        if isinstance(qual.initial, (int, float)):
            q[:] = float(qual.initial)
        elif isinstance(qual.initial, dict):
            for node, v in qual.initial.items():
                if net.has_node(node):
                    q[net.node_index(node)] = float(v)
    return q


def effective_sources(scenario: Scenario, net: Network) -> dict[str, tuple[str, float]]:
    """{node: (source type, strength mg/L)} of the uncontrolled sources the plant runs: the
    .inp's, each replaced by the scenario's ``quality.sources`` entry at the same node; booster
    nodes left out (the controller drives them)."""
    out = {n: (v[0], float(v[1])) for n, v in net.sources.items()}
    if scenario.quality is not None:
        for s in scenario.quality.sources:
            out[s.node] = (s.type, float(s.value))
    for b in scenario.booster_ids:
        out.pop(b, None)
    return out


def effective_source_max(scenario: Scenario, net: Network) -> float:
    """Highest chlorine (mg/L) that enters the network uncontrolled: each reservoir's quality
    (its source where it has one, else its initial quality), each tank's initial quality and
    every CONCEN/SETPOINT source strength elsewhere (MASS sources have no concentration and
    are left out). 0.0 when nothing enters."""
    init = effective_initial(scenario, net)
    src = effective_sources(scenario, net)
    vals = []
    for i, (nid, t) in enumerate(zip(net.node_ids, net.node_types)):
        if nid in scenario.booster_ids:
            continue
        s = src.get(nid)
        if t == "reservoir":
            vals.append(s[1] if s is not None and s[0] != "MASS" else float(init[i]))
        elif t == "tank":
            vals.append(float(init[i]))
            if s is not None and s[0] != "MASS":
                vals.append(s[1])
        elif s is not None and s[0] != "MASS":
            vals.append(s[1])
    return max(vals) if vals else 0.0


def mean_gains(k: np.ndarray, row: np.ndarray, b: np.ndarray, coef: np.ndarray, n_rows: int,
               n_boosters: int, k_from: int = 1, k_to: int | None = None) -> np.ndarray:
    """(n_rows, n_boosters) mean over output steps k_from..k_to of the summed coefficient
    (over delays) of each booster on each row."""
    k_to = int(k.max()) + 1 if (k_to is None and k.size) else (k_to or 1)
    n_k = max(k_to - k_from, 1)
    m = (k >= k_from) & (k < k_to)
    g = np.zeros((n_rows, n_boosters))
    np.add.at(g, (row[m], b[m]), coef[m])
    return g / n_k


def operating_levels(scenario: Scenario, gains: np.ndarray, source_mg_L: float = 0.0,
                     min_gain: float = 0.05) -> np.ndarray:
    """(B,) booster levels (mg/L) that put the monitored nodes nearest their band centres in
    least squares: gains (N, B) x u + (1 - sum of the node's gains) x ``source_mg_L`` (the
    share of the water no booster reaches, at the source level, an upper estimate) = mid-band,
    u within each booster's [u_min, u_max]. A booster whose gains are all below ``min_gain``
    gets the band centre itself (clipped to its bounds)."""
    from scipy.optimize import lsq_linear

    B = len(scenario.boosters)
    lo = np.array([bb.u_min for bb in scenario.boosters], dtype=float)
    hi = np.array([bb.u_max for bb in scenario.boosters], dtype=float)
    mid = np.array([(scenario.band_of(n).low + scenario.band_of(n).high) / 2
                    for n in scenario.monitored_ids])
    g = np.where(gains >= min_gain, gains, 0.0)
    used = g.any(axis=0)
    u = np.clip(np.full(B, float(np.mean(mid)) if mid.size else 0.3), lo, hi)
    rows = g.any(axis=1)
    if used.any() and rows.any():
        free = np.clip(1.0 - gains.sum(axis=1), 0.0, 1.0) * source_mg_L
        A = g[rows][:, used]
        y = (mid - free)[rows]
        lb, ub = lo[used], np.maximum(hi[used], lo[used] + 1e-9)
        u[used] = lsq_linear(A, y, bounds=(lb, ub)).x
    return np.clip(u, lo, hi)
