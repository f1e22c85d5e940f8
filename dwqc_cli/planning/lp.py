"""Joint attainability: which node-steps *no* booster schedule holds in band, all nodes at once.

:mod:`.service` asks, node by node, whether the band is within reach with every booster
at its bounds. Two nodes can each be within reach and still not both: a booster that must dose
high for a far node (small gain) over-doses a near one (gain ~1), or a SETPOINT booster's inflow,
raised by the boosters upstream of it, exceeds a nearby node's high. This module answers the
joint question on the identified nominal model, knowing the whole future:

    min  sum_(n,k) w_nk (s_lo,nk + s_hi,nk) + eps * sum u
    s.t. low_n - s_lo,nk <= y_n(k) = f_n(k) + sum_(b,j) G_nk,bj u_b(j) <= high_n + s_hi,nk
         u_min,b <= u_b(j) <= u_max,b,   s >= 0
         u_b(j) >= inflow_b(j) (predicted; SETPOINT boosters: the outlet is max(u, inflow),
                                so the model is linear on this piece)

over the evaluation window (outputs) and the whole run (inputs, every control step free: no
move blocking, no horizon). The L1 violation is a convex surrogate of "fewest node-steps out of
band"; two reweighting passes (w = 1 / (s + delta), Candes, Wakin & Boyd 2008) concentrate the
violation on as few node-steps as they can. A node-step whose violation stays above
``tol`` mg/L is *jointly unattainable* per the model: the best any controller could do there,
with a perfect model and the future known, still leaves it out of band.

With ``inner`` (node -> mg/L; the feedforward plan's LP, :mod:`.replay`) a second,
cheaper tier (``INNER_WEIGHT`` per mg/L, against >= 1 for the band) prices coming closer than
that to the band's edges, so that among the schedules with the fewest violations the LP takes
one with room on both sides, which a disturbance the model did not see does not push straight
out; the violations it reports are still the band's.

It is a statement about the identified model (its nominal prediction), not about EPANET; the
clairvoyant controller answers the same question on the plant itself. Units: mg/L; control
steps of the model.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from dwqc_cli.config.bands import window_steps

TOL_MG_L = 1e-3          # violation that counts as out of band
REWEIGHT = 2             # reweighting passes after the first LP
DELTA_MG_L = 1e-2        # reweighting offset
MAX_ROWS = 200_000       # output rows x 2 above which the check is skipped (too large an LP)
INNER_WEIGHT = 0.1       # cost per mg/L of a node-step inside ``inner`` of its band's edge


@dataclass(frozen=True)
class JointReach:
    """``ok`` (n_steps, n_monitored) bool: the node-step is in band in the best joint schedule
    (True outside the evaluation window); ``violation`` (same shape) mg/L; ``schedule`` (K, B)
    mg/L the best schedule; ``solved``: False when the LP was skipped or failed (``ok`` all
    True then) with ``note`` saying why."""

    ok: np.ndarray
    violation: np.ndarray
    schedule: np.ndarray | None
    solved: bool
    note: str = ""


def joint_reach(scenario, model, *, tol: float = TOL_MG_L, reweight: int = REWEIGHT,
                cache_dir: str | Path | None = None) -> JointReach:
    """The joint LP of the module docstring.

    Parameters
    ----------
    scenario : Scenario
        Bands, booster bounds and the evaluation window.
    model : StateModel
        The normal state's identified model (:class:`dwqc_cli.identify.model.StateModel`).
    tol : float
        Violation (mg/L) above which a node-step counts as out of band.
    reweight : int
        Reweighting passes after the first LP.
    cache_dir : path, optional
        Keep the result there as a verified entry (:mod:`dwqc_cli.io.cache`) keyed on
        everything it depends on.

    Returns
    -------
    JointReach
        Per node-step in band or not in the best joint schedule, its violation (mg/L) and
        that schedule (mg/L, model booster order); ``solved`` False (with ``note``) when the
        LP was skipped or failed.
    """
    if cache_dir is None:
        return _joint_reach(scenario, model, tol, reweight)
    from dwqc_cli.io.cache import check_shapes, discard, open_entry, put_entry
    key = _cache_key(scenario, model, tol, reweight)
    path = Path(cache_dir) / key
    if open_entry(path, key) is not None:
        try:
            with np.load(path / "joint.npz", allow_pickle=False) as z:
                grid = (model.n_steps, len(scenario.monitored_ids))
                check_shapes(z, {"ok": grid, "violation": grid})
                sched = z["schedule"] if z["schedule"].size else None
                return JointReach(z["ok"], z["violation"], sched, bool(z["solved"]),
                                  str(z["note"]))
        except (OSError, ValueError, KeyError, IndexError) as exc:
            discard(path, f"cannot be read ({type(exc).__name__}: {exc})")
    got = _joint_reach(scenario, model, tol, reweight)
    buf = io.BytesIO()
    np.savez(buf, ok=got.ok, violation=got.violation, solved=got.solved, note=got.note,
             schedule=got.schedule if got.schedule is not None else np.zeros(0))
    put_entry(path, key, lambda staging: (staging / "joint.npz").write_bytes(buf.getvalue()))
    return got


def _cache_key(scenario, model, tol: float, reweight: int) -> str:
    """Key of the joint check: the model by content, bounds, bands, window, the settings."""
    from dwqc_cli.io.cache import make_key
    bmap = {b.node: b for b in scenario.boosters}
    rel = {"kind": "joint_reach-v1", "model_sha256": model.content_sha256(), "tol": tol,
           "reweight": reweight, "bounds": [(b, bmap[b].u_min, bmap[b].u_max)
                                            for b in model.boosters if b in bmap],
           "bands": [(n, scenario.band_of(n).low, scenario.band_of(n).high)
                     for n in scenario.monitored_ids],
           "duration": scenario.time.duration, "evaluation": scenario.evaluation.model_dump()}
    return make_key(rel)


def _joint_reach(scenario, model, tol: float, reweight: int,
                 offset: np.ndarray | None = None, margin: dict[str, float] | None = None,
                 inner: dict[str, float] | None = None) -> JointReach:
    """The LP of the module docstring, uncached. ``offset`` (K, N) mg/L, added to the model's
    prediction of y(1..K), and ``margin`` (node -> mg/L) by which each node's band is shrunk
    on both sides: what an EPANET replay showed the model misses (:mod:`.replay`).
    ``inner`` (node -> mg/L): the inner tier of the module docstring."""
    from dwqc_cli.solver import solve_lp
    from dwqc_cli.errors import SolverError

    dt = float(model.control_step_s)
    mon = scenario.monitored_ids
    N, B = model.n_outputs, model.n_inputs
    ok = np.ones((model.n_steps, len(mon)), dtype=bool)
    viol = np.zeros((model.n_steps, len(mon)))
    rows_of = [model.nodes.index(n) if n in model.nodes else -1 for n in mon]
    duration = float(scenario.time.duration or (model.n_steps - 1) * dt)
    K = min(int(round(duration / dt)), model.n_steps - 1)
    ks = np.arange(1, K + 1)
    win = np.isin(ks, window_steps(scenario, dt, K + 1))
    cols = [j for j, r in enumerate(rows_of) if r >= 0]
    if K < 1 or not win.any() or not cols or len(model.boosters) == 0:
        return JointReach(ok, viol, None, False, "nothing to check")
    kw = np.nonzero(win)[0]
    m = kw.size * len(cols)
    if 2 * m > MAX_ROWS:
        return JointReach(ok, viol, None, False, f"{2 * m} band rows: too large to check")
    G, f = model.prediction(0, K, np.zeros((0, B)))            # y(1..K) | u(0..K-1)
    sel = (kw[:, None] * N + np.array([rows_of[j] for j in cols])[None, :]).reshape(-1)
    Gw, fw = G.tocsr()[sel], f[sel]
    if offset is not None:
        fw = fw + np.asarray(offset, dtype=float)[:K].reshape(-1)[sel]
    mg = [(margin or {}).get(mon[j], 0.0) for j in cols]
    lo = np.tile([scenario.band_of(mon[j]).low + m for j, m in zip(cols, mg)], kw.size)
    hi = np.tile([scenario.band_of(mon[j]).high - m for j, m in zip(cols, mg)], kw.size)
    nu = K * B
    bmap = {b.node: b for b in scenario.boosters}
    ulo = np.tile([bmap[b].u_min for b in model.boosters], K)
    uhi = np.tile([bmap[b].u_max for b in model.boosters], K)
    I, Z = sp.identity(m, format="csr"), sp.csr_matrix((m, m))
    n_in = 2 * m if inner else 0             # inner-tier slacks after the band's
    Zi = sp.csr_matrix((m, n_in))
    A = [sp.hstack([-Gw, -I, Z, Zi]), sp.hstack([Gw, Z, -I, Zi])]
    b = [fw - lo, hi - fw]
    if inner:
        d = np.tile([inner.get(mon[j], 0.0) for j in cols], kw.size)
        rows, rhs = _inner_rows(Gw, fw, lo, hi, d)
        A, b = A + rows, b + rhs
    spc = [i for i, t in enumerate(model.booster_types) if t == "SETPOINT"]
    if spc and len(model.inflow_terms) and K > 1:
        Gi, fi = model.inflow_prediction(0, K, np.zeros((0, B)))   # inflow(1..K)
        r = np.array([(j - 1) * B + c for j in range(1, K) for c in spc])
        # inflow_c(j) - u_c(j) <= 0 for j = 1..K-1 (u(0) meets the initial inflow)
        Ui = sp.csr_matrix((np.ones(r.size), (np.arange(r.size), r + B)), shape=(r.size, nu))
        A.append(sp.hstack([Gi.tocsr()[r] - Ui, sp.csr_matrix((r.size, 2 * m + n_in))]))
        b.append(-fi[r])
    A_ub, b_ub = sp.vstack(A).tocsc(), np.concatenate(b)
    lb = np.concatenate([ulo, np.zeros(2 * m + n_in)])
    ub = np.concatenate([uhi, np.full(2 * m + n_in, np.inf)])
    w = np.ones(2 * m)
    x = None
    for _ in range(1 + reweight):
        c = np.concatenate([np.full(nu, 1e-4 / max(nu, 1)), w, np.full(n_in, INNER_WEIGHT)])
        try:
            feasible, got, _ = solve_lp(c, A_ub, b_ub, np.column_stack([lb, ub]))
        except SolverError:
            feasible = False
        if not feasible:
            if x is None:
                return JointReach(ok, viol, None, False, "the joint LP did not solve")
            break
        x = got
        w = 1.0 / (x[nu:nu + 2 * m] + DELTA_MG_L)
    s = x[nu:nu + m] + x[nu + m:nu + 2 * m]
    v = s.reshape(kw.size, len(cols))
    steps = ks[win]
    viol[np.ix_(steps, cols)] = v
    ok[np.ix_(steps, cols)] = v <= tol
    return JointReach(ok, viol, x[:nu].reshape(K, B), True)


def _inner_rows(Gw: sp.csr_matrix, fw: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                d: np.ndarray) -> tuple[list, list]:
    """Rows of the inner tier (columns u | band slacks lo, hi | inner slacks lo, hi):
    y + t_lo >= lo + d and y - t_hi <= hi - d, t >= 0, for each of the m window node-steps;
    ``d`` (m,) mg/L, capped just short of the band's half-width (the inner band stays
    non-empty)."""
    m = fw.size
    d = np.minimum(d, np.maximum((hi - lo) / 2.0 - 1e-3, 0.0))
    I, Z = sp.identity(m, format="csr"), sp.csr_matrix((m, m))
    return ([sp.hstack([-Gw, Z, Z, -I, Z]), sp.hstack([Gw, Z, Z, Z, -I])],
            [fw - (lo + d), (hi - d) - fw])
