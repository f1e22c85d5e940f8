"""The OSQP wrapper: fixed pattern, in-place updates, warm starts, status -> SolverError."""

import numpy as np
import pytest
import scipy.sparse as sp

from dwqc_cli.errors import SolverError
from dwqc_cli.solver import Pattern, QPProblem, solve_lp


def _box_qp(n=20, seed=0):
    rng = np.random.default_rng(seed)
    M = sp.random(n, n, density=0.2, random_state=seed) + sp.identity(n)
    P = (M.T @ M).tocsc()
    q = rng.normal(size=n)
    A = sp.vstack([sp.identity(n), sp.random(5, n, density=0.5, random_state=seed + 1)]).tocsc()
    l = np.concatenate([-np.ones(n), -np.full(5, 2.0)])
    u = np.concatenate([np.ones(n), np.full(5, 2.0)])
    return P, q, A, l, u


def test_solution_satisfies_kkt_and_bounds():
    P, q, A, l, u = _box_qp()
    qp = QPProblem.build(P, q, A, l, u, eps_abs=1e-8, eps_rel=1e-8)
    s = qp.solve()
    assert s.status == "solved"
    Ax = A @ s.x
    assert np.all(Ax >= l - 1e-6) and np.all(Ax <= u + 1e-6)
    # stationarity: P x + q + A' y = 0
    assert np.abs(P @ s.x + q + A.T @ s.y).max() < 1e-5


def test_warm_started_resolve_needs_few_iterations():
    P, q, A, l, u = _box_qp(60)
    qp = QPProblem.build(P, q, A, l, u)
    cold = qp.solve()
    q2 = q + 1e-3 * np.random.default_rng(1).normal(size=q.size)
    qp.update(q=q2)
    warm = qp.solve()
    qp2 = QPProblem.build(P, q2, A, l, u, warm_starting=False)
    fresh = qp2.solve()
    assert warm.iterations < fresh.iterations
    assert warm.iterations <= max(10, cold.iterations // 3)
    assert np.allclose(warm.x, fresh.x, atol=1e-3)


def test_in_place_matrix_update_matches_fresh_setup():
    P, q, A, l, u = _box_qp(15)
    qp = QPProblem.build(P, q, A, l, u, eps_abs=1e-8, eps_rel=1e-8)
    qp.solve()
    A2 = A.copy()
    A2.data = A2.data * 1.5
    qp.update(Ax=qp.A_pattern.values(A2))
    s = qp.solve()
    ref = QPProblem.build(P, q, A2, l, u, eps_abs=1e-8, eps_rel=1e-8).solve()
    assert np.allclose(s.x, ref.x, atol=1e-5)


def test_pattern_rejects_entries_outside_and_sums_duplicates():
    M = sp.csc_matrix(np.array([[1.0, 0.0], [2.0, 3.0]]))
    pat = Pattern(M)
    C = sp.coo_matrix((np.array([1.0, 1.0]), (np.array([1, 1]), np.array([0, 0]))), shape=(2, 2))
    vals = pat.values(C)
    assert vals.tolist() == [0.0, 2.0, 0.0]
    with pytest.raises(SolverError):
        pat.values(sp.csc_matrix(np.array([[0.0, 1.0], [0.0, 0.0]])))


def test_infeasible_problem_raises_solver_error():
    P = sp.identity(1, format="csc")
    A = sp.csc_matrix(np.array([[1.0], [1.0]]))
    qp = QPProblem.build(P, np.zeros(1), A, np.array([1.0, -np.inf]), np.array([np.inf, -1.0]))
    with pytest.raises(SolverError, match="infeasible"):
        qp.solve()


def test_wrong_update_size_raises():
    P, q, A, l, u = _box_qp(5)
    qp = QPProblem.build(P, q, A, l, u)
    with pytest.raises(SolverError):
        qp.update(Ax=np.zeros(3))


def test_lp_helper():
    ok, x, val = solve_lp(np.array([1.0, 1.0]), sp.csr_matrix(np.array([[-1.0, -1.0]])),
                          np.array([-1.0]), [(0, None), (0, None)])
    assert ok and abs(val - 1.0) < 1e-9
    ok, x, _ = solve_lp(np.array([1.0]), sp.csr_matrix(np.array([[1.0], [-1.0]])),
                        np.array([-1.0, -1.0]), [(None, None)])
    assert not ok and x is None
