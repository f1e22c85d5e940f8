"""The best sensible constant dosing of a scenario (the yardstick 'beats constant' is measured by).

    constant_run(scenario, network, u)           -> ConstantRun (EPANET, every booster held at u)
    best_constant_values(scenario, network)      -> BestConstant (.values {booster: mg/L}, ...)

Model: SETPOINT booster b raises its outlet from its inflow v_b to max(u_b, v_b); a node's
chlorine is y = y_free + G (u - v)_+ (FLOWPACED: the dose adds, v_b = 0 in that formula) with y_free the node's chlorine with every booster passing
its inflow on (u = 0) and G (N, B) the mean booster -> node gains over the evaluation window
(from the EPANET runs themselves: a finite difference around the current point). Each booster
is set to the constant that puts the monitored nodes nearest their band centres in least
squares (u within [max(u_min, inflow), u_max]), then refined by ``iterations`` Newton steps on
fresh EPANET runs at the candidate values (the response is not linear: SETPOINT masking, decay
of mixed water). The candidate with the highest fraction of (node, step) samples in band over
the evaluation window is kept (no dosing among the candidates; ties to the least chlorine
added). Units: mg/L; window in s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dwqc_cli.config import Scenario
from dwqc_cli.config.bands import band_arrays, in_band, window_steps
from dwqc_cli.config.checks import resolved_duration
from dwqc_cli.plant import Network


@dataclass(frozen=True)
class ConstantRun:
    """One EPANET run with every booster held constant: chlorine (K+1, N) at the monitored
    nodes and (K+1, B) at the booster nodes (their outlet), sampled at the control times."""

    u: np.ndarray
    y: np.ndarray
    v: np.ndarray
    in_band: float               # fraction of (node, step) samples in band, evaluation window
    per_node_in_band: np.ndarray


@dataclass(frozen=True)
class BestConstant:
    values: dict[str, float]
    in_band: float
    per_node_in_band: dict[str, float]
    free_mean_mg_L: dict[str, float]      # each node with every booster passing (u = 0)
    inflow_mean_mg_L: dict[str, float]    # each booster's inflow with u = 0
    gains: np.ndarray                     # (N, B) mean gains used
    tried: list[tuple[dict, float]] = field(default_factory=list)
    free_in_band: float = 0.0             # in band with every booster adding nothing


def _window(sc: Scenario, net: Network) -> np.ndarray:
    """The evaluation window's control steps (:func:`dwqc_cli.config.bands.window_steps`)."""
    dt = float(sc.time.control_step)
    return window_steps(sc, dt, int(round(resolved_duration(sc, net) / dt)) + 1)


def constant_run(sc: Scenario, net: Network, u: np.ndarray) -> ConstantRun:
    """Run the plant with every booster held at ``u`` (mg/L; MASS mg/min) for the scenario's
    duration (one :func:`dwqc_cli.plant.responses.run_schedule`)."""
    from dwqc_cli.plant.responses import run_schedule

    u = np.asarray(u, float)
    run = run_schedule(sc, net, u[None, :])
    y, v = run.chlorine, run.outlet
    w = _window(sc, net)
    w = w[w < y.shape[0]]
    lo, hi = band_arrays(sc)
    ok = in_band(y[w], lo, hi)
    return ConstantRun(u=u, y=y, v=v, in_band=float(ok.mean()) if ok.size else 0.0,
                       per_node_in_band=ok.mean(axis=0) if ok.size else np.zeros(y.shape[1]))


def _lsq(G: np.ndarray, r: np.ndarray, lo: np.ndarray, hi: np.ndarray, u0: np.ndarray
         ) -> np.ndarray:
    """u in [lo, hi] minimising |G (u - u0) - r|^2 (small ridge toward u0)."""
    from scipy.optimize import lsq_linear

    B = G.shape[1]
    A = np.vstack([G, 1e-2 * np.eye(B)])
    b = np.concatenate([r + G @ u0, 1e-2 * u0])
    hi = np.maximum(hi, lo + 1e-9)
    return lsq_linear(A, b, bounds=(lo, hi)).x


def _pick(tried: list, v_eff: np.ndarray) -> tuple:
    """The candidate (u, ConstantRun) holding the most samples in band; among those holding
    as many, the one adding the least chlorine above the boosters' inflows (sum over boosters
    of (u - v_eff)_+, mg/L): where no dosing already holds the band the yardstick is no
    dosing, not a dose that holds it at more cost."""
    return max(tried, key=lambda t: (round(t[1].in_band, 9),
                                     -float(np.clip(t[0] - v_eff, 0.0, None).sum())))


def best_constant_values(sc: Scenario, net: Network, *, gains: np.ndarray | None = None,
                         iterations: int = 2, probe_mg_L: float = 0.1,
                         scales: tuple[float, ...] = (0.7, 1.3)) -> BestConstant:
    """The best sensible constant dosing of ``sc`` (see the module docstring): a run with every
    booster passing (u = 0) gives the free response and inflows; ``gains`` (N, B) mean
    booster -> node gains (e.g. :func:`dwqc_cli.partition.step_gains` over the window), else
    one run per booster at inflow + ``probe_mg_L``; then least squares to the band centres
    and ``iterations`` Newton refinements on fresh runs, then the doses above the inflows
    scaled by each of ``scales``, and no dosing at all (u = 0, where every u_min is 0); the
    candidate with the most samples in band wins, ties to the least chlorine added
    (:func:`_pick`). 2 + iterations + len(scales) EPANET runs (+ B without ``gains``)."""
    B = len(sc.boosters)
    w = _window(sc, net)
    umin = np.array([b.u_min for b in sc.boosters], float)
    umax = np.array([b.u_max for b in sc.boosters], float)
    mid = np.array([(sc.band_of(n).low + sc.band_of(n).high) / 2 for n in sc.monitored_ids])
    free = constant_run(sc, net, np.zeros(B))
    y0, v0 = free.y[w].mean(axis=0), free.v[w].mean(axis=0)
    sp_mask = np.array([b.type == "SETPOINT" for b in sc.boosters])
    v_eff = np.where(sp_mask, v0, 0.0)          # FLOWPACED / MASS: the dose adds to the inflow
    base = np.clip(v_eff + probe_mg_L, umin, umax)
    r_base = constant_run(sc, net, base)
    G = np.zeros((len(mid), B)) if gains is None else np.asarray(gains, float)
    for b in range(B if gains is None else 0):
        u = base.copy()
        u[b] = min(base[b] + probe_mg_L, umax[b])
        if u[b] <= base[b] + 1e-6:
            u[b] = max(base[b] - probe_mg_L, umin[b])
        du = u[b] - base[b]
        if abs(du) < 1e-6:
            continue
        G[:, b] = (constant_run(sc, net, u).y[w].mean(axis=0) - r_base.y[w].mean(axis=0)) / du
    G = np.clip(G, 0.0, None)
    lo_u = np.clip(np.maximum(umin, v_eff), umin, umax)
    tried = [(base, r_base)]
    u = _lsq(G, mid - r_base.y[w].mean(axis=0), lo_u, umax, base)
    for _ in range(max(iterations, 1)):
        run = constant_run(sc, net, u)
        tried.append((u, run))
        u = _lsq(G, mid - run.y[w].mean(axis=0), lo_u, umax, u)
    best_u, best = _pick(tried, v_eff)
    for f in scales:           # short search on the in-band fraction itself around the optimum
        u = np.clip(lo_u + f * (best_u - lo_u), lo_u, umax)
        run = constant_run(sc, net, u)
        tried.append((u, run))
    if not umin.any():         # no dosing at all (every booster adds nothing): a candidate too
        tried.append((np.zeros(B), free))
    best_u, best = _pick(tried, v_eff)
    ids = sc.booster_ids
    return BestConstant(
        values={b: round(float(x), 4) for b, x in zip(ids, best_u)}, in_band=best.in_band,
        per_node_in_band={n: float(x) for n, x in zip(sc.monitored_ids, best.per_node_in_band)},
        free_mean_mg_L={n: float(x) for n, x in zip(sc.monitored_ids, y0)},
        inflow_mean_mg_L={b: float(x) for b, x in zip(ids, v0)}, gains=G,
        tried=[({b: float(x) for b, x in zip(ids, uu)}, r.in_band) for uu, r in tried],
        free_in_band=float(free.in_band))
