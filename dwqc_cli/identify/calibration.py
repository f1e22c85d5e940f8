"""Output-error bound of an identified state (thesis 3.7.2, bounded output error), from data
the validation never sees: cross-fitting over the output experiments. Each fold's model
(nominal and box, fitted on the other folds) is run with the max terms on the held-out inputs;
how far the held-out output falls outside the fold model's interval is the output error. The
bound at (k, node) is the envelope over the held-out experiments and |k' - k| <= w, floored per
node by the pooled quantile of the excess (a split-conformal argument). Units: mg/L."""

from __future__ import annotations

import numpy as np

from dwqc_cli.identify.estimate import estimate
from dwqc_cli.identify.model import StateModel, Terms
from dwqc_cli.identify.simulation import simulate_with_max


def _with_terms(model: StateModel, terms: Terms, free, free_lo, free_hi, **kw) -> StateModel:
    return StateModel(state=model.state, boosters=model.boosters,
                      booster_types=model.booster_types, nodes=model.nodes,
                      control_step_s=model.control_step_s, n_steps=model.n_steps, terms=terms,
                      free=free, free_lo=free_lo, free_hi=free_hi,
                      inflow_terms=kw.get("inflow_terms", model.inflow_terms),
                      inflow_free=kw.get("inflow_free", model.inflow_free),
                      output_error=kw.get("output_error", model.output_error),
                      metadata=kw.get("metadata", model.metadata))


def _window_max(a: np.ndarray, w: int) -> np.ndarray:
    """Running max over |k' - k| <= w along axis 0."""
    if w <= 0:
        return a.copy()
    out = a.copy()
    for s in range(1, w + 1):
        out[s:] = np.maximum(out[s:], a[:-s])
        out[:-s] = np.maximum(out[:-s], a[s:])
    return out


def calibrate_output_error(box_model: StateModel, outs, X: np.ndarray, active: np.ndarray,
                           usable: np.ndarray, U: np.ndarray, Y_out: np.ndarray, settings,
                           kw: dict, nodes, noise: np.ndarray | None = None
                           ) -> tuple[np.ndarray, np.ndarray, dict, dict]:
    """(sigma (K, N) output-error bound, held-out residuals (E, K, N), the full box model's
    max-term simulation of the output experiments, the calibration record for the metadata).
    ``outs`` the output structure, X/active/usable/U/Y_out the output experiments' arrays,
    ``settings`` the identification Settings (calibration_folds, error_window_steps,
    error_quantile, error_factor), ``kw`` the estimator keywords. ``noise`` (K, N): the
    plant's output minus an estimation experiment's on the same input where the experiments
    ran at a finer quality tolerance (mg/L: the plant's segment-merging error); its per-node
    ``error_quantile`` of |noise| is added to the bound."""
    E, K, N = Y_out.shape
    folds = max(2, min(settings.calibration_folds, E))
    resid = np.zeros((E, K, N))
    exc = np.zeros((E, K, N))
    for f in range(folds):
        te = np.arange(E) % folds == f
        tr = ~te
        ef = estimate(outs.k, outs.row, outs.b, outs.d, outs.prior, N, X[tr], active[tr],
                      Y_out[tr], usable[tr], **kw)
        mf = _with_terms(box_model, Terms(outs.k, outs.row, outs.b, outs.d, ef.nominal,
                                          ef.lo, ef.hi).sorted_by_k(),
                         ef.free, ef.free_lo, ef.free_hi)
        sf = simulate_with_max(mf, U[te])
        resid[te] = Y_out[te] - sf["y"]
        exc[te] = np.maximum(Y_out[te] - sf["y_hi"], sf["y_lo"] - Y_out[te])
    full = simulate_with_max(box_model, U, bounds=False)
    exc = np.maximum(exc, 0.0)
    exc[:, 0] = 0.0
    floor = np.quantile(exc[:, 1:].reshape(-1, N), settings.error_quantile, axis=0)
    sigma = np.maximum(_window_max(exc.max(axis=0), settings.error_window_steps), floor)
    merge = (np.quantile(np.abs(noise[1:]), settings.error_quantile, axis=0)
             if noise is not None else np.zeros(N))
    sigma = (sigma + merge[None, :]) * settings.error_factor
    record = {"folds": folds, "window_steps": settings.error_window_steps,
              "quantile": settings.error_quantile,
              "floor_mg_L": {n: float(x) for n, x in zip(nodes, floor)},
              "factor": settings.error_factor,
              "cv_rmse_mg_L": float(np.sqrt(np.mean(resid[:, 1:] ** 2))),
              "segment_merging_mg_L": ({n: float(x) for n, x in zip(nodes, merge)}
                                       if noise is not None else None)}
    return sigma, resid, full, record
