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
HARD_ITERATIONS = 1.0    # simplex iterations per band row above which a first pass was hard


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
    rel = {"kind": "joint_reach-v2", "model_sha256": model.content_sha256(), "tol": tol,
           "reweight": reweight, "bounds": [(b, bmap[b].u_min, bmap[b].u_max)
                                            for b in model.boosters if b in bmap],
           "bands": [(n, scenario.band_of(n).low, scenario.band_of(n).high)
                     for n in scenario.monitored_ids],
           "duration": scenario.time.duration, "evaluation": scenario.evaluation.model_dump()}
    return make_key(rel)


def _joint_reach(scenario, model, tol: float, reweight: int,
                 offset: np.ndarray | None = None, margin: dict | None = None,
                 inner: dict[str, float] | None = None) -> JointReach:
    """The LP of the module docstring, uncached. ``offset`` (K, N) mg/L, added to the model's
    prediction of y(1..K), and ``margin`` (node -> mg/L, on both sides, or a (low side, high
    side) pair) by which each node's band is shrunk: what an EPANET replay showed the model
    misses, and room for declared faults (:mod:`.replay`).
    ``inner`` (node -> mg/L): the inner tier of the module docstring."""
    lp = JointLP.build(scenario, model, inner=bool(inner))
    if isinstance(lp, str):
        n = (model.n_steps, len(scenario.monitored_ids))
        return JointReach(np.ones(n, dtype=bool), np.zeros(n), None, False, lp)
    return lp.solve(tol, reweight, offset, margin, inner)


class JointLP:
    """The joint LP of one scenario and identified model, assembled once and kept in one
    HiGHS instance (:class:`dwqc_cli.solver.LinearProgram`) across its reweighting passes
    (only the costs change between them).

    Columns: u (K*B, time-major) | s_lo, s_hi (m each: band slacks) | with an inner tier
    t_lo, t_hi (m each, 0 <= t <= d). Rows: m band rows, ranged,

        lo + d - f <= G u + s_lo - s_hi + t_lo - t_hi <= hi - d - f     (d = 0 without a tier)

    and the SETPOINT rows ``inflow(j) - u(j) <= 0``. Every slack is priced (t at INNER_WEIGHT,
    s at the band's weight plus INNER_WEIGHT), so at an optimum at most one side is non-zero
    and the cheaper t fills first: s_lo + s_hi is the distance to the band, t the distance to
    the inner band up to d, the same costs as one row per side and tier (the inner tier's
    rows share the band rows' G instead of repeating it). Build with :meth:`build`; m = window
    steps x modelled monitored nodes."""

    def __init__(self, **kw):
        self.__dict__.update(kw)
        self.prog = None

    @staticmethod
    def build(scenario, model, inner: bool = False) -> "JointLP | str":
        """The LP's data (the matrix assembled, not yet solved; with ``inner`` the inner
        tier's columns), or why there is none (str: nothing to check, or too large an LP)."""
        dt = float(model.control_step_s)
        mon = scenario.monitored_ids
        N, B = model.n_outputs, model.n_inputs
        rows_of = [model.nodes.index(n) if n in model.nodes else -1 for n in mon]
        duration = float(scenario.time.duration or (model.n_steps - 1) * dt)
        K = min(int(round(duration / dt)), model.n_steps - 1)
        ks = np.arange(1, K + 1)
        win = np.isin(ks, window_steps(scenario, dt, K + 1))
        cols = [j for j, r in enumerate(rows_of) if r >= 0]
        if K < 1 or not win.any() or not cols or len(model.boosters) == 0:
            return "nothing to check"
        kw = np.nonzero(win)[0]
        m = kw.size * len(cols)
        if 2 * m > MAX_ROWS:
            return f"{2 * m} band rows: too large to check"
        G, f = model.prediction(0, K, np.zeros((0, B)))            # y(1..K) | u(0..K-1)
        sel = (kw[:, None] * N + np.array([rows_of[j] for j in cols])[None, :]).reshape(-1)
        Gw = G.tocsr()[sel]
        nu = K * B
        bmap = {b.node: b for b in scenario.boosters}
        n_in = 2 * m if inner else 0             # inner-tier slacks after the band's
        I = sp.identity(m, format="csr")
        A = [sp.hstack([Gw, I, -I] + ([I, -I] if inner else []))]
        spc = [i for i, t in enumerate(model.booster_types) if t == "SETPOINT"]
        inflow_hi = np.zeros(0)
        if spc and len(model.inflow_terms) and K > 1:
            Gi, fi = model.inflow_prediction(0, K, np.zeros((0, B)))   # inflow(1..K)
            r = np.array([(j - 1) * B + c for j in range(1, K) for c in spc])
            # inflow_c(j) - u_c(j) <= 0 for j = 1..K-1 (u(0) meets the initial inflow)
            Ui = sp.csr_matrix((np.ones(r.size), (np.arange(r.size), r + B)), shape=(r.size, nu))
            A.append(sp.hstack([Gi.tocsr()[r] - Ui, sp.csr_matrix((r.size, 2 * m + n_in))]))
            inflow_hi = -fi[r]
        band = [scenario.band_of(mon[j]) for j in cols]
        return JointLP(
            mon=mon, K=K, B=B, nu=nu, m=m, kw=kw, cols=cols, steps=ks[win], sel=sel,
            n_steps=model.n_steps, fw=f[sel], A=sp.vstack(A, format="csc"), n_in=n_in,
            inflow_hi=inflow_hi, band_lo=np.array([b.low for b in band]),
            band_hi=np.array([b.high for b in band]),
            lb=np.concatenate([np.tile([bmap[b].u_min for b in model.boosters], K),
                               np.zeros(2 * m + n_in)]),
            ub=np.concatenate([np.tile([bmap[b].u_max for b in model.boosters], K),
                               np.full(2 * m + n_in, np.inf)]))

    def _bounds(self, offset, margin, inner) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row_lo, row_hi, column ub) for a correction: ``offset`` (K, N) added to the
        prediction, bands shrunk by ``margin`` (node -> mg/L on both sides, or (low side,
        high side)), inner tier at ``inner`` (node ->
        mg/L, capped just short of the band's half-width: the inner band stays non-empty)."""
        fw = self.fw
        if offset is not None:
            fw = fw + np.asarray(offset, dtype=float)[:self.K].reshape(-1)[self.sel]
        names = [self.mon[j] for j in self.cols]
        mg = np.array([np.broadcast_to((margin or {}).get(n, 0.0), 2) for n in names],
                      dtype=float).reshape(len(names), 2)
        lo = np.tile(self.band_lo + mg[:, 0], self.kw.size)
        hi = np.tile(self.band_hi - mg[:, 1], self.kw.size)
        ub = self.ub
        d = np.zeros(self.m)
        if self.n_in:
            d = np.tile([(inner or {}).get(n, 0.0) for n in names], self.kw.size)
            d = np.minimum(d, np.maximum((hi - lo) / 2.0 - 1e-3, 0.0))
            ub = np.concatenate([self.ub[:self.nu + 2 * self.m], d, d])
        return (np.concatenate([lo + d - fw, np.full(self.inflow_hi.size, -np.inf)]),
                np.concatenate([hi - d - fw, self.inflow_hi]), ub)

    def solve(self, tol: float, reweight: int, offset=None, margin=None, inner=None
              ) -> JointReach:
        """Solve for one correction (see :func:`_joint_reach`): 1 + ``reweight`` passes."""
        from dwqc_cli.solver import LinearProgram
        from dwqc_cli.errors import SolverError
        nu, m = self.nu, self.m
        ok = np.ones((self.n_steps, len(self.mon)), dtype=bool)
        viol = np.zeros((self.n_steps, len(self.mon)))
        rlo, rhi, ub = self._bounds(offset, margin, inner)
        tier = INNER_WEIGHT if self.n_in else 0.0
        w, x = np.ones(2 * m), None
        method = "simplex"
        for i in range(1 + reweight):
            c = np.concatenate([np.full(nu, 1e-4 / max(nu, 1)), w + tier,
                                np.full(self.n_in, tier)])
            try:
                if self.prog is None:
                    self.prog = LinearProgram(c, self.A, rlo, rhi, self.lb, ub)
                else:
                    self.prog.set_cost(c)
                feasible, got, _ = self.prog.solve(method)
            except SolverError:
                feasible = False
            if not feasible:
                if x is None:
                    return JointReach(ok, viol, None, False, "the joint LP did not solve")
                break
            x = got
            w = 1.0 / (x[nu:nu + 2 * m] + DELTA_MG_L)
            # the first reweighting changes the costs wholesale: where the first pass took the
            # simplex many iterations (a hard LP, ~2x the interior point's time on ky8), the
            # interior point solves it; later passes move the weights a little: dual simplex,
            # hot-started from the last optimal basis (a few hundred iterations)
            method = "ipm" if i == 0 and self.prog.iterations > HARD_ITERATIONS * m else "simplex"
        v = (x[nu:nu + m] + x[nu + m:nu + 2 * m]).reshape(self.kw.size, len(self.cols))
        viol[np.ix_(self.steps, self.cols)] = v
        ok[np.ix_(self.steps, self.cols)] = v <= tol
        return JointReach(ok, viol, x[:nu].reshape(self.K, self.B), True)

