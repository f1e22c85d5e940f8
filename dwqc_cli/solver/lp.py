"""A linear programme set up once and solved again after its costs or row bounds change (HiGHS).

    minimise   c' x
    subject to row_lo <= A x <= row_hi,   lb <= x <= ub

:class:`LinearProgram` keeps one HiGHS instance: after :meth:`~LinearProgram.set_cost` or
:meth:`~LinearProgram.set_row_bounds` the next :meth:`~LinearProgram.solve` starts from the
previous optimal basis (a hot start), which for a reweighted L1 problem (only the costs change)
takes a fraction of the iterations of a fresh solve. Ranged rows (both bounds finite) hold a
two-sided constraint in one row.

HiGHS is the solver scipy's ``linprog(method="highs")`` runs; this module drives the HiGHS
binding scipy ships (``scipy.optimize._highspy._core``). Where that binding is missing (another
scipy build), the same class solves each call afresh with ``linprog``: same answers, no hot
start. :func:`solve_lp` is the one-shot form.

Status: optimal -> (True, x, c'x); infeasible -> (False, None, nan); anything else (unbounded,
"unbounded or infeasible", a solver error) raises :class:`~dwqc_cli.errors.SolverError`, as
``linprog``'s status codes were mapped before.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from dwqc_cli.errors import SolverError

try:                                        # the HiGHS binding bundled with scipy
    from scipy.optimize._highspy import _core as _h
except ImportError:                         # pragma: no cover - other scipy builds
    _h = None


_METHODS = {"choose": "highs", "simplex": "highs-ds", "ipm": "highs-ipm"}   # -> linprog's


def _finite_or_inf(v: np.ndarray) -> np.ndarray:
    """``v`` as float with +-inf kept (HiGHS' infinity is IEEE inf)."""
    return np.ascontiguousarray(v, dtype=float)


class LinearProgram:
    """The LP of the module docstring, kept between solves.

    Parameters
    ----------
    c : (n,) array
        Costs.
    A : (m, n) sparse matrix
        Constraint matrix (any scipy sparse format; kept as CSC).
    row_lo, row_hi : (m,) arrays
        Row bounds; -inf / +inf where a side is free.
    lb, ub : (n,) arrays
        Column bounds; -inf / +inf where free.
    """

    def __init__(self, c, A, row_lo, row_hi, lb, ub):
        self._A = sp.csc_matrix(A, dtype=float)
        self._A.sort_indices()
        m, n = self._A.shape
        self._c = _finite_or_inf(c).copy()
        self._rlo, self._rhi = _finite_or_inf(row_lo).copy(), _finite_or_inf(row_hi).copy()
        self._lb, self._ub = _finite_or_inf(lb).copy(), _finite_or_inf(ub).copy()
        if not (self._c.size == self._lb.size == self._ub.size == n
                and self._rlo.size == self._rhi.size == m):
            raise SolverError(f"LP of {m} rows x {n} columns given vectors of the wrong size")
        self._highs = None
        self.iterations = 0          # simplex + interior-point iterations of the last solve
        if _h is not None:
            self._highs = self._build()

    def _build(self):
        """A HiGHS instance holding the model (quiet; dual simplex, as linprog runs it)."""
        m, n = self._A.shape
        lp = _h.HighsLp()
        lp.num_col_, lp.num_row_ = n, m
        lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n, m
        lp.a_matrix_.format_ = _h.MatrixFormat.kColwise
        lp.a_matrix_.start_ = self._A.indptr.astype(np.int32)
        lp.a_matrix_.index_ = self._A.indices.astype(np.int32)
        lp.a_matrix_.value_ = self._A.data
        lp.col_cost_, lp.col_lower_, lp.col_upper_ = self._c, self._lb, self._ub
        lp.row_lower_, lp.row_upper_ = self._rlo, self._rhi
        h = _h._Highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("log_to_console", False)
        h.setOptionValue("simplex_strategy", 1)          # dual simplex
        if h.passModel(lp) == _h.HighsStatus.kError:
            raise SolverError(f"LP of {m} rows x {n} columns rejected by HiGHS")
        return h

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        return self._A.shape

    def set_cost(self, c) -> None:
        """New costs (n,); the next solve starts from the current basis."""
        c = _finite_or_inf(c)
        if c.size != self._c.size:
            raise SolverError(f"LP cost of size {c.size}, {self._c.size} expected")
        self._c = c.copy()
        if self._highs is not None:
            n = c.size
            self._highs.changeColsCost(n, np.arange(n, dtype=np.int32), self._c)

    def set_row_bounds(self, row_lo, row_hi) -> None:
        """New row bounds (m,) each; the next solve starts from the current basis."""
        lo, hi = _finite_or_inf(row_lo), _finite_or_inf(row_hi)
        if lo.size != self._rlo.size or hi.size != self._rhi.size:
            raise SolverError(f"LP row bounds of size {lo.size}/{hi.size}, "
                              f"{self._rlo.size} expected")
        old_lo, old_hi = self._rlo, self._rhi
        self._rlo, self._rhi = lo.copy(), hi.copy()
        if self._highs is not None:
            h, rows = self._highs, np.nonzero((lo != old_lo) | (hi != old_hi))[0]
            if hasattr(h, "changeRowsBounds"):
                h.changeRowsBounds(rows.size, rows.astype(np.int32), lo[rows], hi[rows])
            else:                                 # scipy's binding: one row at a time
                for r in rows.tolist():
                    h.changeRowBounds(r, lo[r], hi[r])

    def set_col_bounds(self, lb, ub) -> None:
        """New column bounds (n,) each; the next solve starts from the current basis."""
        lb, ub = _finite_or_inf(lb), _finite_or_inf(ub)
        if lb.size != self._lb.size or ub.size != self._ub.size:
            raise SolverError(f"LP column bounds of size {lb.size}/{ub.size}, "
                              f"{self._lb.size} expected")
        old_lb, old_ub = self._lb, self._ub
        self._lb, self._ub = lb.copy(), ub.copy()
        if self._highs is not None:
            h, cols = self._highs, np.nonzero((lb != old_lb) | (ub != old_ub))[0]
            if cols.size:
                h.changeColsBounds(cols.size, cols.astype(np.int32), lb[cols], ub[cols])

    def solve(self, method: str = "choose") -> tuple[bool, np.ndarray | None, float]:
        """Solve (the simplex hot-started after a change).

        Parameters
        ----------
        method : {"choose", "simplex", "ipm"}
            HiGHS' ``solver`` option: its own choice, dual simplex (hot-started from the
            last optimal basis), or interior point with crossover (no hot start; an optimal
            basis for the next simplex solve).

        Returns
        -------
        (feasible, x, objective)
            ``(True, x (n,), c'x)`` at an optimum, ``(False, None, nan)`` when infeasible.

        Raises
        ------
        SolverError
            Unbounded, undecided ("unbounded or infeasible") or a solver failure.
        """
        if method not in _METHODS:
            raise SolverError(f"LP method {method!r}: one of {', '.join(_METHODS)}")
        if self._highs is None:
            return self._solve_linprog(_METHODS[method])
        h = self._highs
        h.setOptionValue("solver", method)
        if h.run() == _h.HighsStatus.kError:
            raise SolverError(f"LP failed: {h.modelStatusToString(h.getModelStatus())}")
        st, info = h.getModelStatus(), h.getInfo()
        self.iterations = int(info.simplex_iteration_count) + int(info.ipm_iteration_count)
        if st == _h.HighsModelStatus.kOptimal:
            x = np.array(h.getSolution().col_value, dtype=float)
            return True, x, float(info.objective_function_value)
        if st == _h.HighsModelStatus.kInfeasible:
            return False, None, float("nan")
        raise SolverError(f"LP failed: {h.modelStatusToString(st)}")

    def _solve_linprog(self, method: str) -> tuple[bool, np.ndarray | None, float]:
        """The fallback: ``linprog`` on the inequality form, afresh."""
        from scipy.optimize import linprog
        up, low = np.isfinite(self._rhi), np.isfinite(self._rlo)
        A = sp.vstack([self._A[up], -self._A[low]], format="csr")
        b = np.concatenate([self._rhi[up], -self._rlo[low]])
        bounds = np.column_stack([np.where(np.isfinite(self._lb), self._lb, -np.inf),
                                  self._ub])
        res = linprog(self._c, A_ub=A if A.shape[0] else None, b_ub=b if b.size else None,
                      bounds=bounds, method=method)
        self.iterations = int(getattr(res, "nit", 0) or 0)
        if res.status == 0:
            return True, res.x, float(res.fun)
        if res.status == 2:
            return False, None, float("nan")
        raise SolverError(f"LP failed: {res.message}")


def _bounds(bounds, n: int) -> np.ndarray:
    """(n, 2) float column bounds from linprog-style ``bounds`` (None or nan: unbounded; one
    (lo, hi) pair for every column)."""
    if isinstance(bounds, np.ndarray) and bounds.dtype != object:
        bd = np.asarray(bounds, dtype=float).reshape(-1, 2).copy()
    else:
        pairs = list(bounds)
        if len(pairs) == 2 and n != 2 and not hasattr(pairs[0], "__len__"):
            pairs = [tuple(pairs)] * n
        bd = np.array([[-np.inf if a is None else a, np.inf if b is None else b]
                       for a, b in pairs], dtype=float).reshape(-1, 2)
    if bd.shape[0] == 1 and n != 1:
        bd = np.tile(bd, (n, 1))
    bd[np.isnan(bd[:, 0]), 0] = -np.inf
    bd[np.isnan(bd[:, 1]), 1] = np.inf
    return bd


def solve_lp(c: np.ndarray, A_ub: sp.spmatrix | None, b_ub: np.ndarray | None,
             bounds: list[tuple[float | None, float | None]] | np.ndarray,
             A_eq: sp.spmatrix | None = None, b_eq: np.ndarray | None = None
             ) -> tuple[bool, np.ndarray | None, float]:
    """min c'x s.t. A_ub x <= b_ub, A_eq x = b_eq, bounds (HiGHS), solved once.

    Parameters
    ----------
    c : (n,) array
    A_ub, b_ub : sparse (m1, n) and (m1,), optional
    bounds : (n, 2) array or list of (lo, hi) pairs, None meaning unbounded
    A_eq, b_eq : sparse (m2, n) and (m2,), optional

    Returns
    -------
    (feasible, x, c'x)
        ``(False, None, nan)`` when infeasible; any other failure raises SolverError.
    """
    c = np.asarray(c, dtype=float)
    n = c.size
    bd = _bounds(bounds, n)
    blocks, lo, hi = [], [], []
    if A_ub is not None and A_ub.shape[0]:
        blocks.append(sp.csr_matrix(A_ub))
        hi.append(np.asarray(b_ub, dtype=float))
        lo.append(np.full(A_ub.shape[0], -np.inf))
    if A_eq is not None and A_eq.shape[0]:
        blocks.append(sp.csr_matrix(A_eq))
        hi.append(np.asarray(b_eq, dtype=float))
        lo.append(np.asarray(b_eq, dtype=float))
    A = sp.vstack(blocks, format="csc") if blocks else sp.csc_matrix((0, n))
    prog = LinearProgram(c, A, np.concatenate(lo) if lo else np.zeros(0),
                         np.concatenate(hi) if hi else np.zeros(0), bd[:, 0], bd[:, 1])
    return prog.solve()
