"""Point-parametric estimation over a given structure (thesis 3.7.2, 3.9, eqs. 3.38-3.52).

For each output row r and control step k the regressor of experiment e is
phi_e(k) = [x_e(b_1, k - d_1), ..., x_e(b_M, k - d_M), 1]   (booster outlets, then the free term)
and y_e(k) its observed output. Per (r, k), vectorised over all (r, k) at once:

1. **Nominal** theta(k): least squares over the usable experiments, with a small ridge toward the
   structure's prior (so steps with fewer usable experiments than parameters stay well posed).
   ``ls`` is the same fit without the prior (pure LS, minimum-norm), reported for comparison.
2. **Set-membership box** [theta - rho, theta + rho] (eqs. 3.50-3.52): a box centred on the
   nominal (its Chebyshev centre) such that *every experiment's output is explained by some
   parameter vector in the box* -- because phi >= 0 that is |y_e - phi_e' theta| <= phi_e' rho --
   where the residuals are **leave-one-out** residuals (each experiment is explained even when
   the nominal was fitted without it). "Tight" is the mean interval width over the experiments,
   sum_m mean_e(phi_em) rho_m. ``box='scaled'`` (default) solves it in closed form, vectorised
   over all (r, k), on the cone rho = s [(1 - lam)|theta|, lam] (9 values of lam, the best kept;
   feasible for the full LP, so the guarantee holds); ``box='lp'`` solves the full LP with HiGHS
   (block-diagonal, slow). The output-error bound that makes the interval hold on new inputs is
   calibrated on top of this box in :mod:`.pipeline`.

Units: everything mg/L; coefficients dimensionless.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

_BUCKETS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128)


@dataclass(frozen=True)
class Estimate:
    nominal: np.ndarray      # (T,) per term
    lo: np.ndarray
    hi: np.ndarray
    ls: np.ndarray
    free: np.ndarray         # (K, R)
    free_lo: np.ndarray
    free_hi: np.ndarray
    free_ls: np.ndarray
    n_used: np.ndarray       # (K, R) usable experiments per step
    loo_rms: np.ndarray | None = None   # (K, R) rms leave-one-out residual over experiments


def estimate(k: np.ndarray, row: np.ndarray, b: np.ndarray, d: np.ndarray, prior: np.ndarray,
             n_rows: int, X: np.ndarray, active: np.ndarray, Y: np.ndarray, usable: np.ndarray, *,
             ridge: float = 1e-3, margin: float = 1e-4, lp_chunk: int = 4000,
             box: str = "scaled", free_ridge: float = 1e-9, free_prior: float = 0.0,
             ridge_per_param: float = 0.0) -> Estimate:
    """Estimate terms (k, row, b, d, prior) from experiments.

    X (E, K, B) regressor values per input step; ``active`` (E, K, B) whether X is exact there;
    Y (E, K, R) observed outputs at sample k; ``usable`` (E, K, R) observation valid.
    ``margin`` (mg/L) is added to every residual the box must explain.
    ``box``: 'scaled' (closed form, see :func:`_radii_scaled`), 'lp' (HiGHS, :func:`_radii`)
    or 'none' (nominal only: lo = hi = nominal, for cross-fitting). ``free_ridge`` pulls the free
    term toward ``free_prior`` (mg/L). Long because the least squares, leave-one-out
    residuals and box radii are one vectorised pass over all (row, step) groups, bucketed by
    parameter count; splitting it would copy the group arrays between functions."""
    E, K, _B = X.shape
    R = n_rows
    T = k.size
    g = row.astype(np.int64) * K + k.astype(np.int64)          # group of each term
    order = np.lexsort((d, b, g))
    g_s = g[order]
    counts = np.bincount(g_s, minlength=R * K)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.empty(T, dtype=np.int64)
    slot[order] = np.arange(T) - start[g_s]
    nominal = np.zeros(T); lo = np.zeros(T); hi = np.zeros(T); ls = np.zeros(T)
    free = np.zeros(R * K); flo = np.zeros(R * K); fhi = np.zeros(R * K); fls = np.zeros(R * K)
    n_used = np.zeros(R * K, dtype=np.int64)
    loo_rms = np.zeros(R * K)
    lp_blocks: list[tuple] = []
    bucket_of = np.searchsorted(_BUCKETS, counts)
    for bi in np.unique(bucket_of):
        groups = np.nonzero(bucket_of == bi)[0]
        P = (_BUCKETS[bi] if bi < len(_BUCKETS) else int(counts[groups].max())) + 1
        Gb = groups.size
        gpos = np.full(R * K, -1, dtype=np.int64)
        gpos[groups] = np.arange(Gb)
        tmask = gpos[g] >= 0
        ti = np.nonzero(tmask)[0]
        tg, ts = gpos[g[ti]], slot[ti]
        jj = k[ti] - d[ti]
        A = np.zeros((Gb, E, P))
        A[:, :, P - 1] = 1.0
        A[tg, :, ts] = X[:, jj, b[ti]].T
        act = np.ones((Gb, E), dtype=bool)
        np.logical_and.at(act, (np.repeat(tg, E), np.tile(np.arange(E), tg.size)),
                          active[:, jj, b[ti]].T.ravel())
        gk, gr = groups % K, groups // K
        y = Y[:, gk, gr].T                                        # (Gb, E)
        W = (act & usable[:, gk, gr].T).astype(float)
        lam = np.full((Gb, P), 1.0)                               # padded slots -> 0
        pr = np.zeros((Gb, P))
        # ridge grows with the parameter count per usable experiment (many-term steps, e.g.
        # long looped paths, are otherwise estimated with a large variance)
        nP = np.bincount(tg, minlength=Gb).astype(float)
        lam[tg, ts] = ridge + ridge_per_param * (nP / max(E, 1))[tg]
        pr[tg, ts] = prior[ti]
        lam[:, P - 1] = free_ridge
        pr[:, P - 1] = free_prior
        AW = A * W[:, :, None]
        AWt = AW.transpose(0, 2, 1)
        N = AWt @ A
        rhs = (AWt @ y[:, :, None])[:, :, 0]
        idx = np.arange(P)
        N_r = N.copy(); N_r[:, idx, idx] += lam
        th = np.linalg.solve(N_r, (rhs + lam * pr)[:, :, None])[:, :, 0]
        N_l = N.copy(); N_l[:, idx, idx] += np.where(lam >= 1.0, 1.0, 1e-7)
        th_ls = np.linalg.solve(N_l, rhs[:, :, None])[:, :, 0]
        Ninv = np.linalg.inv(N_r)
        h = ((A @ Ninv) * A).sum(axis=2) * W
        res = y - (A @ th[:, :, None])[:, :, 0]
        loo = res / np.maximum(1.0 - h, 0.05)
        need = (np.abs(loo) + margin) * W
        nominal[ti] = th[tg, ts]
        ls[ti] = th_ls[tg, ts]
        free[groups] = th[:, P - 1]
        fls[groups] = th_ls[:, P - 1]
        n_used[groups] = W.sum(axis=1).astype(np.int64)
        loo_rms[groups] = np.sqrt((loo ** 2 * W).sum(axis=1) / np.maximum(W.sum(axis=1), 1))
        real = np.zeros((Gb, P), dtype=bool)
        real[tg, ts] = True
        real[:, P - 1] = True
        lp_blocks.append((groups, tg, ts, ti, A, W, need, real, th))
    # --- set-membership radii, block-diagonal LPs (HiGHS) ------------------------------------
    for groups, tg, ts, ti, A, W, need, real, th in lp_blocks:
        Gb, E_, P = A.shape
        rho = np.zeros((Gb, P))
        if box == "lp":
            for c0 in range(0, Gb, max(1, lp_chunk // P)):
                c1 = min(Gb, c0 + max(1, lp_chunk // P))
                rho[c0:c1] = _radii(A[c0:c1], W[c0:c1], need[c0:c1], real[c0:c1])
        elif box == "scaled":
            rho = _radii_scaled(A, W, need, real, th)
        lo[ti] = th[tg, ts] - rho[tg, ts]
        hi[ti] = th[tg, ts] + rho[tg, ts]
        flo[groups] = th[:, P - 1] - rho[:, P - 1]
        fhi[groups] = th[:, P - 1] + rho[:, P - 1]
    shp = (R, K)
    return Estimate(nominal=nominal, lo=lo, hi=hi, ls=ls,
                    free=free.reshape(shp).T.copy(), free_lo=flo.reshape(shp).T.copy(),
                    free_hi=fhi.reshape(shp).T.copy(), free_ls=fls.reshape(shp).T.copy(),
                    n_used=n_used.reshape(shp).T.copy(), loo_rms=loo_rms.reshape(shp).T.copy())


def _radii(A: np.ndarray, W: np.ndarray, need: np.ndarray, real: np.ndarray) -> np.ndarray:
    """min sum_gp c_gp rho_gp  s.t.  A_ge . rho_g >= need_ge (usable e), rho >= 0; c = mean A."""
    G, E, P = A.shape
    cnt = np.maximum(W.sum(axis=1, keepdims=True), 1.0)
    c = ((A * W[:, :, None]).sum(axis=1) / cnt + 1e-6) * real
    gi, ei = np.nonzero(W > 0)
    if gi.size == 0:
        return np.zeros((G, P))
    rows = np.repeat(np.arange(gi.size), P)
    cols = (gi[:, None] * P + np.arange(P)[None, :]).ravel()
    vals = -A[gi, ei, :].ravel()
    keep = vals != 0
    A_ub = sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(gi.size, G * P))
    b_ub = -need[gi, ei]
    bounds = np.column_stack([np.zeros(G * P), np.where(real, np.inf, 0.0).ravel()])
    from scipy.optimize import linprog  # HiGHS; imported here (slow import, LP route only)
    r = linprog(c.ravel(), A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if r.status != 0 or r.x is None:
        # infeasible cannot happen (the free column is all ones); fall back to the free term
        out = np.zeros((G, P))
        out[:, -1] = need.max(axis=1)
        return out
    return np.maximum(r.x.reshape(G, P), 0.0)


_MIX = np.linspace(0.0, 1.0, 9)


def _radii_scaled(A: np.ndarray, W: np.ndarray, need: np.ndarray, real: np.ndarray,
                  th: np.ndarray) -> np.ndarray:
    """Closed-form box radii, vectorised over all groups: the LP of :func:`_radii` restricted to
    the cone rho = s * [(1 - lam) * |theta|, lam] (coefficients widened in proportion to their
    size, the free term by lam mg/L). For a shape, the smallest feasible scale is
    s = max_e need_e / (A_e . shape) (every experiment explained); of the shapes
    lam in {0, 1/8, ..., 1} the one with the smallest mean interval width c . rho is taken.
    Feasible for the LP, so every estimation experiment is still explained by the box."""
    G, E, P = A.shape
    cnt = np.maximum(W.sum(axis=1), 1.0)
    c = (A * W[:, :, None]).sum(axis=1) / cnt[:, None]              # (G, P) mean regressor
    coef = np.abs(th) * real
    coef[:, -1] = 0.0
    a_coef = (A @ coef[:, :, None])[:, :, 0]                           # A_e . |theta|
    a_free = A[:, :, -1]                                               # = 1
    best = np.full(G, np.inf)
    out = np.zeros((G, P))
    has = (W > 0).any(axis=1)
    for lam in _MIX:
        den = (1.0 - lam) * a_coef + lam * a_free
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(W > 0, need / np.maximum(den, 1e-300), 0.0)
            ratio = np.where((W > 0) & (den <= 1e-12) & (need > 0), np.inf, ratio)
        sc = ratio.max(axis=1)
        fin = np.isfinite(sc)
        sc = np.where(fin, sc, 0.0)
        obj = np.where(fin, sc * ((1.0 - lam) * (c * coef).sum(axis=1) + lam * c[:, -1]), np.inf)
        better = obj < best - 1e-15
        best = np.where(better, obj, best)
        shape = np.concatenate([(1.0 - lam) * coef[:, :-1], np.full((G, 1), lam)], axis=1)
        out = np.where(better[:, None], sc[:, None] * shape, out)
    out[~has] = 0.0
    return out * real
