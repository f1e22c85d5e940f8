"""The LP kept between solves (dwqc_cli/solver/lp.py) and the joint LP built on it
(dwqc_cli/planning/lp.py).

A hot-started solve after a cost or row-bound change must give what a fresh solve of the changed
LP gives (objective to solver tolerance); ranged rows hold two-sided constraints; infeasible and
unbounded LPs keep their mapping. The joint LP's ranged form (one row per node-step, the inner
tier's slacks sharing it) must price every schedule as the one-row-per-side-and-tier LP of its
docstring does: both are solved here on a synthetic model and their optima compared."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from dwqc_cli.errors import SolverError
from dwqc_cli.solver import LinearProgram, solve_lp
from synthetic import synthetic_model


def _random_lp(seed: int, m: int = 60, n: int = 40):
    rng = np.random.default_rng(seed)
    A = sp.random(m, n, density=0.2, random_state=seed, format="csc") - \
        sp.random(m, n, density=0.1, random_state=seed + 1, format="csc")
    x0 = rng.uniform(0, 1, n)                          # a feasible point: the LP is feasible
    r = A @ x0
    lo, hi = r - rng.uniform(0.1, 1, m), r + rng.uniform(0.1, 1, m)
    lo[::3] = -np.inf                                  # some one-sided rows
    return A, lo, hi, np.zeros(n), np.full(n, 2.0), rng


def _fresh(c, A, lo, hi, lb, ub):
    up, low = np.isfinite(hi), np.isfinite(lo)
    res = linprog(c, A_ub=sp.vstack([A[up], -A[low]]), b_ub=np.concatenate([hi[up], -lo[low]]),
                  bounds=np.column_stack([lb, ub]), method="highs")
    assert res.status == 0
    return res.fun


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hot_started_solves_match_fresh_solves(seed):
    A, lo, hi, lb, ub, rng = _random_lp(seed)
    n = A.shape[1]
    c = rng.normal(size=n)
    prog = LinearProgram(c, A, lo, hi, lb, ub)
    ok, x, f = prog.solve()
    assert ok and abs(f - _fresh(c, A, lo, hi, lb, ub)) < 1e-7
    assert np.all(A @ x <= hi + 1e-7) and np.all(A[np.isfinite(lo)] @ x >= lo[np.isfinite(lo)] - 1e-7)
    for method in ("simplex", "ipm", "choose"):
        c = rng.normal(size=n)
        prog.set_cost(c)
        ok, x, f = prog.solve(method)
        assert ok and abs(f - _fresh(c, A, lo, hi, lb, ub)) < 1e-6
        assert abs(f - c @ x) < 1e-7
    lo2, hi2 = lo - 0.05, hi + rng.uniform(-0.05, 0.05, hi.size)
    prog.set_row_bounds(lo2, hi2)
    ok, _, f = prog.solve()
    assert ok and abs(f - _fresh(c, A, lo2, hi2, lb, ub)) < 1e-6


def test_infeasible_and_unbounded_lps_keep_their_mapping():
    A = sp.csc_matrix(np.array([[1.0, 1.0]]))
    prog = LinearProgram(np.array([1.0, 1.0]), A, np.array([3.0]), np.array([4.0]),
                         np.zeros(2), np.ones(2))           # x1 + x2 <= 2 < 3
    ok, x, f = prog.solve()
    assert not ok and x is None and np.isnan(f)
    free = LinearProgram(np.array([-1.0, 0.0]), A, np.array([-np.inf]), np.array([1.0]),
                         np.full(2, -np.inf), np.full(2, np.inf))
    with pytest.raises(SolverError):
        free.solve()
    with pytest.raises(SolverError):
        prog.solve("barrier")
    with pytest.raises(SolverError):
        prog.set_cost(np.ones(3))


def test_solve_lp_reads_linprog_style_bounds_and_equalities():
    c = np.array([1.0, 2.0, 0.0])
    A_eq, b_eq = sp.csr_matrix(np.array([[1.0, 1.0, 1.0]])), np.array([1.0])
    ok, x, f = solve_lp(c, None, None, [(0, None), (0.25, None), (None, 0.5)], A_eq, b_eq)
    assert ok and np.allclose(x, [0.25, 0.25, 0.5]) and abs(f - 0.75) < 1e-9


def _scenario(model, low=0.2, high=0.4, u_max=1.5):
    band = SimpleNamespace(low=low, high=high)
    return SimpleNamespace(
        monitored_ids=list(model.nodes), band_of=lambda n: band,
        boosters=[SimpleNamespace(node=b, u_min=0.0, u_max=u_max) for b in model.boosters],
        time=SimpleNamespace(duration=200 * model.control_step_s),
        evaluation=SimpleNamespace(start=None, end=None, model_dump=lambda: {}))


def _reference(scenario, model, high: float, inner_d: float | None):
    """The joint LP of planning/lp.py's docstring written out one row per side and tier
    (first pass, unit band weights), solved fresh: the objective the ranged form must reach."""
    from dwqc_cli.config.bands import window_steps
    from dwqc_cli.planning.lp import INNER_WEIGHT
    dt = model.control_step_s
    K, B, N = 200, model.n_inputs, model.n_outputs
    G, f = model.prediction(0, K, np.zeros((0, B)))
    ks = np.arange(1, K + 1)
    kw = np.nonzero(np.isin(ks, window_steps(scenario, dt, K + 1)))[0]
    sel = (kw[:, None] * N + np.arange(N)[None, :]).reshape(-1)
    Gw, fw = G.tocsr()[sel], f[sel]
    m, nu = sel.size, K * B
    lo, hi = np.full(m, 0.2), np.full(m, high)
    I, Z = sp.identity(m), sp.csr_matrix((m, m))
    n_in = 2 * m if inner_d is not None else 0
    Zi = sp.csr_matrix((m, n_in))
    A, b = [sp.hstack([-Gw, -I, Z, Zi]), sp.hstack([Gw, Z, -I, Zi])], [fw - lo, hi - fw]
    if inner_d is not None:
        A += [sp.hstack([-Gw, Z, Z, -I, Z]), sp.hstack([Gw, Z, Z, Z, -I])]
        b += [fw - (lo + inner_d), (hi - inner_d) - fw]
    c = np.concatenate([np.full(nu, 1e-4 / nu), np.ones(2 * m), np.full(n_in, INNER_WEIGHT)])
    bounds = [(0.0, 1.5)] * nu + [(0, None)] * (2 * m + n_in)
    res = linprog(c, A_ub=sp.vstack(A), b_ub=np.concatenate(b), bounds=bounds, method="highs")
    assert res.status == 0
    return res.fun, res.x[nu:nu + m] + res.x[nu + m:nu + 2 * m]


@pytest.mark.parametrize("high,inner_d", [(0.4, None), (0.4, 0.09), (0.25, None), (0.25, 0.02)])
def test_the_ranged_joint_lp_prices_schedules_as_one_row_per_side(high, inner_d):
    """First pass (reweight=0) of the joint LP against the reference LP: same optimum; with a
    narrow band (0.2-0.25 mg/L, out of reach at many node-steps) the violation it reports is
    the reference's total."""
    from dwqc_cli.planning.lp import JointLP
    model = synthetic_model(3, 2, n_steps=300, seed=3)
    sc = _scenario(model, high=high)
    lp = JointLP.build(sc, model, inner=inner_d is not None)
    inner = None if inner_d is None else {n: inner_d for n in model.nodes}
    got = lp.solve(1e-3, 0, inner=inner)
    assert got.solved
    ok, x, fun = lp.prog.solve()              # the optimum just found (nothing changed)
    nu, m = lp.nu, lp.m
    s = x[nu:nu + m] + x[nu + m:nu + 2 * m]
    ref_fun, ref_s = _reference(sc, model, high, inner_d)
    assert abs(fun - ref_fun) < 1e-6 * max(1.0, abs(ref_fun))
    assert abs(s.sum() - ref_s.sum()) < 1e-5 * max(1.0, ref_s.sum()) + 1e-6
    if high == 0.25:
        assert ref_s.sum() > 0.1                 # the case has violations to price
    if inner_d:
        assert ref_fun > 1e-3                    # ... and room inside the band to price
    # every schedule the LP returns respects the bounds
    assert got.schedule.min() >= -1e-9 and got.schedule.max() <= 1.5 + 1e-9
