"""Fit diagnostics of an identified state: validation metrics against a fresh EPANET run,
the model against EPANET at the boosters' constant operating levels (:func:`regime_fit`),
the inflow fit, node-to-node coefficients, booster->node impact summaries and the nodes whose
fit misses the tolerances (with the reason). Units: mg/L; coefficients dimensionless."""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.identify.estimate import estimate
from dwqc_cli.identify.model import StateModel
from dwqc_cli.identify.simulation import simulate_with_max
from dwqc_cli.plant import Network


def inflow_fit(model: StateModel, X: np.ndarray, Yin: np.ndarray, usable: np.ndarray) -> dict:
    """In-sample one-step fit of the inflow rows on the observed pass-through samples (measured
    regressors), per SETPOINT booster with observations."""
    it = model.inflow_terms
    K = min(model.n_steps, X.shape[1])
    pred = np.broadcast_to(model.inflow_free[:K], (X.shape[0], K, model.n_inputs)).copy()
    ok = (it.k < K) & (it.k - it.d >= 0)
    k, r, b, d, v = it.k[ok], it.row[ok], it.b[ok], it.d[ok], it.nominal[ok]
    for e in range(X.shape[0]):
        np.add.at(pred[e], (k, r), v * X[e, k - d, b])
    out = {}
    for bi, bid in enumerate(model.boosters):
        m = usable[:, :K, bi]
        if m.sum() == 0:
            continue
        err = (pred[:, :, bi] - Yin[:, :K, bi])[m]
        out[bid] = {"n_obs": int(m.sum()), "rmse_mg_L": float(np.sqrt(np.mean(err ** 2))),
                    "max_abs_mg_L": float(np.max(np.abs(err)))}
    return out


def validation_metrics(model: StateModel, y_true: np.ndarray, sim: dict, sim_ls: dict,
                       k_from: int = 1) -> dict:
    """RMSE / max |error| / fraction inside the bounds interval, overall and per node."""
    sl = slice(k_from, y_true.shape[0])
    err = sim["y"][sl] - y_true[sl]
    err_ls = sim_ls["y"][sl] - y_true[sl]
    tol = 1e-9
    inside = (y_true[sl] >= sim["y_lo"][sl] - tol) & (y_true[sl] <= sim["y_hi"][sl] + tol)
    width = sim["y_hi"][sl] - sim["y_lo"][sl]
    per = {}
    for n, node in enumerate(model.nodes):
        per[node] = {"validation_rmse_mg_L": float(np.sqrt(np.mean(err[:, n] ** 2))),
                     "validation_max_abs_mg_L": float(np.max(np.abs(err[:, n]))),
                     "validation_inside_bounds_fraction": float(np.mean(inside[:, n])),
                     "ls_validation_rmse_mg_L": float(np.sqrt(np.mean(err_ls[:, n] ** 2))),
                     "mean_interval_width_mg_L": float(np.mean(width[:, n]))}
    return {"validation_rmse_mg_L": float(np.sqrt(np.mean(err ** 2))),
            "validation_max_abs_mg_L": float(np.max(np.abs(err))),
            "validation_inside_bounds_fraction": float(np.mean(inside)),
            "ls_validation_rmse_mg_L": float(np.sqrt(np.mean(err_ls ** 2))),
            "ls_validation_max_abs_mg_L": float(np.max(np.abs(err_ls))),
            "mean_interval_width_mg_L": float(np.mean(width)),
            "validation_steps": [int(k_from), int(y_true.shape[0] - 1)],
            "nodes": per}


def regime_fit(model: StateModel, run, midx: np.ndarray, k_from: int = 1) -> dict:
    """The model against EPANET with every booster held at its operating level.

    Parameters
    ----------
    model : StateModel
        The identified model (its max terms decide where a SETPOINT booster passes its inflow).
    run : ExperimentResult
        The constant EPANET run: ``u`` (K, B) mg/L, ``quality`` (K+1, n_nodes) mg/L.
    midx : (N,) int array
        Network indices of the model's monitored nodes.
    k_from : int
        First sample compared (row 0 is the initial state).

    Returns
    -------
    dict
        ``levels_mg_L`` (B,), ``rmse_mg_L`` / ``max_abs_mg_L`` over every node and sample, and
        per node ``rmse_mg_L``, ``max_abs_mg_L`` and ``mean_bias_mg_L`` (model - EPANET)."""
    K = min(model.n_steps, run.u.shape[0])
    y_true = run.quality[:K][:, midx]
    err = simulate_with_max(model, run.u[:K], bounds=False)["y"][k_from:K] - y_true[k_from:]
    per = {node: {"rmse_mg_L": float(np.sqrt(np.mean(err[:, n] ** 2))),
                  "max_abs_mg_L": float(np.max(np.abs(err[:, n]))),
                  "mean_bias_mg_L": float(np.mean(err[:, n]))}
           for n, node in enumerate(model.nodes)}
    return {"levels_mg_L": [round(float(x), 6) for x in run.u[0]],
            "rmse_mg_L": float(np.sqrt(np.mean(err ** 2))),
            "max_abs_mg_L": float(np.max(np.abs(err))), "nodes": per}


def node_to_node_fit(scenario: Scenario, net: Network, faults: list, K: int, dt: float,
                     Q: np.ndarray, settings, hour: tuple[float, float] = (10.0, 11.0)
                     ) -> dict:
    """Node-to-node models (thesis 3.4.1.2) for ``settings.node_pairs`` (src, dst): the
    structure (delays, prior coefficients of every link feeding dst) from the partition stage's
    :func:`node_to_node` in this state's hydraulics, the coefficients estimated by the same
    point-parametric estimator from the output experiments' node qualities ``Q`` (E, K+1, n).
    Returns per pair the summed src -> dst coefficient over hour ``hour`` (prior / nominal / box)."""
    pairs = [(a, b) for a, b in settings.node_pairs if net.has_node(a) and net.has_node(b)]
    if not pairs:           # (the benchmark's pair on another network: no hydraulics to run)
        return {}
    try:
        from dwqc_cli.hydraulics import state_hydraulics
        from dwqc_cli.partition import node_to_node
    except ImportError:  # pragma: no cover - partition stage absent
        return {}
    k0, k1 = int(round(hour[0] * 3600 / dt)), int(round(hour[1] * 3600 / dt))
    out = {}
    if k1 >= K:
        return out
    # hydraulics only as far as the reported hour needs (plus the longest transit)
    Kn = min(K, k1 + int(round(3 * 3600 / dt)))
    st = state_hydraulics(net, faults, duration_s=Kn * dt, control_step_s=dt, scenario=scenario)
    n2n = node_to_node(net, st, dt)
    K = Kn
    Q = Q[:, :K + 1]
    for src, dst in pairs:
        j = net.node_index(dst)
        sel = (n2n.dst == j) & (n2n.m >= 1) & (n2n.m < K) & (n2n.d >= 1)
        srcs = np.unique(n2n.src[sel])
        if srcs.size == 0:
            continue
        col = np.searchsorted(srcs, n2n.src[sel])
        m, d, c = n2n.m[sel], n2n.d[sel], n2n.coef[sel]
        key = np.stack([m, col, d], axis=1)
        uq, inv = np.unique(key, axis=0, return_inverse=True)
        prior = np.zeros(len(uq))
        np.add.at(prior, inv.ravel(), c)
        m, col, d = uq[:, 0], uq[:, 1], uq[:, 2]
        Xn = Q[:, :K, :][:, :, srcs]                   # y_src(j) at sample j
        Yn = Q[:, :K, j][:, :, None]
        est = estimate(m, np.zeros_like(m), col, d, prior, 1, Xn, np.ones_like(Xn, bool), Yn,
                       np.ones_like(Yn, bool), ridge=settings.ridge, box=settings.box)
        s_i = int(np.searchsorted(srcs, net.node_index(src)))
        if s_i >= srcs.size or srcs[s_i] != net.node_index(src):
            out[f"{src}->{dst}"] = {"hour": list(hour), "linked": False}
            continue
        mine = col == s_i

        def summed(v):
            a = np.zeros(K)
            np.add.at(a, m[mine], v[mine])
            return a[k0:k1 + 1]

        nom, pri = summed(est.nominal), summed(prior)
        out[f"{src}->{dst}"] = {
            "hour": list(hour), "linked": True,
            "sources": [net.node_ids[i] for i in srcs],
            "prior_min": float(pri.min()), "prior_max": float(pri.max()),
            "nominal_min": float(nom.min()), "nominal_max": float(nom.max()),
            "nominal_mean": float(nom.mean()), "lo_min": float(summed(est.lo).min()),
            "hi_max": float(summed(est.hi).max())}
    return out


def pair_coefficients(model: StateModel, booster: str, node: str, which: str = "nominal"
                      ) -> np.ndarray:
    """(n_steps,) impact coefficient of ``booster`` on ``node`` summed over its delay set,
    per output step k (the quantity of thesis Figs 6.16-6.20)."""
    t = model.terms
    b, n = model.boosters.index(str(booster)), model.nodes.index(str(node))
    m = (t.b == b) & (t.row == n)
    out = np.zeros(model.n_steps)
    np.add.at(out, t.k[m], getattr(t, which)[m])
    return out


def impact_summary(model: StateModel, hour: tuple[float, float] = (10.0, 11.0)) -> dict:
    """Per (booster -> node) pair with terms: min/max of the nominal summed coefficient and of
    its box in ``hour`` (h)."""
    dt = model.control_step_s
    k0, k1 = int(round(hour[0] * 3600 / dt)), int(round(hour[1] * 3600 / dt))
    t = model.terms
    out = {}
    pairs = sorted(set(zip(t.b.tolist(), t.row.tolist())))
    for b, n in pairs:
        bid, nid = model.boosters[b], model.nodes[n]
        nom = pair_coefficients(model, bid, nid)[k0:k1 + 1]
        if not np.any(nom):
            continue
        lo = pair_coefficients(model, bid, nid, "lo")[k0:k1 + 1]
        hi = pair_coefficients(model, bid, nid, "hi")[k0:k1 + 1]
        out[f"{bid}->{nid}"] = {"hour": list(hour), "nominal_min": float(nom.min()),
                                "nominal_max": float(nom.max()), "lo_min": float(lo.min()),
                                "hi_max": float(hi.max())}
    return out


def missed_nodes(model: StateModel, fit: dict, gains: np.ndarray, horizon_steps: int,
                 rmse_tol: float = 0.005, max_tol: float = 0.02, min_gain: float = 0.05
                 ) -> dict:
    """{node: {rmse, max, reason, handling}} for the monitored nodes whose validation error
    (fresh EPANET run) exceeds ``rmse_tol`` or ``max_tol`` mg/L. ``gains`` (N, B): mean summed
    booster -> node coefficient over the run. The reason names what the numbers show:
    no booster reaches the node (largest gain below ``min_gain``: its chlorine is the network's
    own, which the model carries as the free response), the booster's water arrives only after
    the horizon, or a controlled node whose transport the per-step model misses (pump/tank
    switches or slow mains inside a control step). Handling: the calibrated output-error bound
    (``output_error``) is part of the model's interval (``free_lo``/``free_hi``), which the
    robust feasibility check and ``safety_zone: auto`` read; a run's kpis.json says how its
    MPC's band rows compare with it (:func:`dwqc_cli.results.misfits.model_misfits`)."""
    out = {}
    t = model.terms
    for n, node in enumerate(model.nodes):
        d = fit["nodes"][node]
        rmse, mx = d["validation_rmse_mg_L"], d["validation_max_abs_mg_L"]
        if rmse <= rmse_tol and mx <= max_tol:
            continue
        g = gains[n] if gains.size else np.zeros(0)
        gmax = float(g.max()) if g.size else 0.0
        m = t.row == n
        dmin = int(t.d[m].min()) if m.any() else None
        if gmax < min_gain:
            reason = (f"no booster reaches it (largest mean gain {gmax:.3f} < {min_gain}): its "
                      f"chlorine is the network's own, carried as the free response")
        elif dmin is not None and dmin >= horizon_steps:
            reason = (f"the boosters' water arrives after {dmin} steps, past the "
                      f"{horizon_steps}-step horizon")
        else:
            b = int(np.argmax(g))
            reason = (f"controlled (gain {gmax:.3f} from {model.boosters[b]}) but the per-step "
                      f"model misses part of its transport (switches or slow mains inside a "
                      f"control step)")
        sig = model.output_error
        widen = float(sig[1:, n].mean()) if sig is not None else 0.0
        out[node] = {"validation_rmse_mg_L": rmse, "validation_max_abs_mg_L": mx,
                     "max_gain": gmax, "reason": reason,
                     "handling": f"output-error bound (mean {widen:.4f} mg/L) in the model's "
                                 f"interval (robust feasibility check, safety_zone auto)"}
    return out
