"""Model simulation with the SETPOINT max terms (outlet = max(u, predicted inflow)) and the
parameter-box output interval, for single runs or batches of experiments. Units: mg/L."""

from __future__ import annotations

import numpy as np

from dwqc_cli.identify.model import StateModel


def simulate_with_max(model: StateModel, u: np.ndarray, bounds: bool = True) -> dict:
    """Simulate outputs for inputs ``u`` ((K, B), or (E, K, B) for a batch of experiments), with
    each SETPOINT booster's outlet v(j) = max(u(j), predicted inflow at t_{j+1}) (the model's max
    terms), sequentially.

    Returns y (K, N) nominal, y_lo/y_hi the interval the parameter boxes predict (for each term
    the smaller/larger of lo*v and hi*v, plus free_lo/free_hi: valid for inputs of either sign),
    v (K, B) and inflow (K+1, B) predicted, all in mg/L; row k is sample t_k (row 0 the free
    response). With a batch every array gets a leading experiment axis."""
    single = u.ndim == 2
    U = u[None] if single else u
    Eb = U.shape[0]
    K = min(model.n_steps, U.shape[1])
    B, N = model.n_inputs, model.n_outputs
    sp_mask = np.array([t == "SETPOINT" for t in model.booster_types])
    it = model.inflow_terms
    inflow_free = model.inflow_free if model.inflow_free is not None else np.zeros((model.n_steps, B))
    v = np.array(U[:, :K], dtype=float)
    inflow = np.zeros((Eb, K + 1, B))
    inflow[:, 0] = inflow_free[0]
    if len(it) and sp_mask.any():
        o = np.argsort(it.k, kind="stable")
        ks, rows, bs, ds, th = it.k[o], it.row[o], it.b[o], it.d[o], it.nominal[o]
        bnd = np.searchsorted(ks, np.arange(K + 2))
        # one-hot scatter matrix per step: inflow[kk] = free + contrib @ S
        for j in range(K):
            kk = j + 1
            if kk < model.n_steps:
                s0, s1 = bnd[kk], bnd[kk + 1]
                jj = kk - ds[s0:s1]
                x = np.where(jj >= 0, v[:, np.maximum(jj, 0), bs[s0:s1]], 0.0)  # (Eb, M)
                val = np.repeat(inflow_free[kk][None], Eb, axis=0)
                if s1 > s0:
                    S = np.zeros((s1 - s0, B))
                    S[np.arange(s1 - s0), rows[s0:s1]] = th[s0:s1]
                    val += x @ S
                inflow[:, kk] = val
            else:
                inflow[:, kk] = inflow[:, kk - 1]
            v[:, j] = np.where(sp_mask, np.maximum(U[:, j], inflow[:, kk]), U[:, j])
    out = {"y": _simulate_batch(model, v, "nominal")[:, :K]}
    if bounds:
        lo, hi = _interval_batch(model, v)
        out["y_lo"], out["y_hi"] = lo[:, :K], hi[:, :K]
    out["v"] = v
    out["inflow"] = inflow
    return {k: a[0] for k, a in out.items()} if single else out


def _simulate_batch(model: StateModel, v: np.ndarray, which: str) -> np.ndarray:
    """model.simulate for a batch v (E, K, B) -> (E, K + 1, N)."""
    Eb, K, B = v.shape
    H = min(K, model.n_steps - 1)
    G, f = model.prediction(0, H, np.zeros((0, B)), which)
    y = (G @ v[:, :H].reshape(Eb, -1).T).T + f
    free0 = {"nominal": model.free, "lo": model.free_lo, "hi": model.free_hi}[which][0]
    return np.concatenate([np.broadcast_to(free0, (Eb, 1, model.n_outputs)),
                           y.reshape(Eb, H, model.n_outputs)], axis=1)


def _interval_batch(model: StateModel, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval outputs for a batch of inputs of either sign (see StateModel.prediction_interval)."""
    vp, vn = np.maximum(v, 0.0), np.minimum(v, 0.0)
    lo_p, hi_p = _simulate_batch(model, vp, "lo"), _simulate_batch(model, vp, "hi")
    # negative parts: terms only (the free response is already in the positive part)
    Eb, K, B = v.shape
    H = min(K, model.n_steps - 1)
    if np.any(vn):
        Gl, _ = model.prediction(0, H, np.zeros((0, B)), "lo")
        Gh, _ = model.prediction(0, H, np.zeros((0, B)), "hi")
        x = vn[:, :H].reshape(Eb, -1).T
        lo_n = (Gh @ x).T.reshape(Eb, H, -1)
        hi_n = (Gl @ x).T.reshape(Eb, H, -1)
        lo_p[:, 1:] += lo_n
        hi_p[:, 1:] += hi_n
    # lo <= hi term by term is guaranteed by the estimation; keep the order safe anyway
    return np.minimum(lo_p, hi_p), np.maximum(lo_p, hi_p)
