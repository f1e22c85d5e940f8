"""A quadratic programme set up once and updated in place (the only module that imports osqp).

    minimise   1/2 x' P x + q' x
    subject to l <= A x <= u

``P`` (upper triangle used) and ``A`` are scipy sparse matrices whose *sparsity pattern* is
fixed when the problem is built; afterwards only their values (``Px``, ``Ax``, in the CSC data
order of the pattern, see :class:`Pattern`) and the vectors ``q``, ``l``, ``u`` change. Each
solve is warm-started from whatever :meth:`QPProblem.warm_start` was last given (callers pass
the shifted previous solution), else from the previous solution.

Solver status is mapped onto dwqc's errors: a solved or inaccurate-but-usable answer is
returned; an infeasible, non-convex or broken problem raises :class:`~dwqc_cli.errors.SolverError`
(callers whose constraints are all soft never see infeasibility).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from dwqc_cli.errors import SolverError

_OK = {osqp.SolverStatus.OSQP_SOLVED: "solved",
       osqp.SolverStatus.OSQP_SOLVED_INACCURATE: "solved_inaccurate",
       osqp.SolverStatus.OSQP_MAX_ITER_REACHED: "max_iter",
       osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: "time_limit"}
_BAD = {osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: "primal infeasible",
        osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: "primal infeasible (inaccurate)",
        osqp.SolverStatus.OSQP_DUAL_INFEASIBLE: "dual infeasible (unbounded)",
        osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE: "dual infeasible (inaccurate)",
        osqp.SolverStatus.OSQP_NON_CVX: "non-convex",
        osqp.SolverStatus.OSQP_SIGINT: "interrupted",
        osqp.SolverStatus.OSQP_UNSOLVED: "unsolved"}

_INFTY = float(osqp.constant("OSQP_INFTY"))

DEFAULT_SETTINGS = dict(eps_abs=1e-5, eps_rel=1e-4, max_iter=4000, polishing=False,
                        adaptive_rho=True, check_termination=5, verbose=False, warm_starting=True)


class Pattern:
    """A fixed sparsity pattern (CSC, sorted, no duplicates) and fast value scatter onto it.

    ``Pattern(M)`` freezes M's pattern. :meth:`index` gives, for (row, col) pairs, the position
    in the CSC data array (raising when a pair is outside the pattern); :meth:`values` builds the
    data array of a matrix whose entries lie inside the pattern (duplicates are summed)."""

    def __init__(self, M: sp.spmatrix):
        M = sp.csc_matrix(M, copy=True)
        M.sum_duplicates()
        M.sort_indices()
        self.shape = M.shape
        self.indptr = M.indptr.astype(np.int64)
        self.indices = M.indices.astype(np.int64)
        self.nnz = int(M.nnz)
        cols = np.repeat(np.arange(M.shape[1], dtype=np.int64), np.diff(self.indptr))
        self._keys = cols * M.shape[0] + self.indices      # ascending by construction

    def matrix(self, data: np.ndarray | None = None) -> sp.csc_matrix:
        d = np.ones(self.nnz) if data is None else np.asarray(data, dtype=float)
        return sp.csc_matrix((d, self.indices, self.indptr), shape=self.shape)

    def index(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        keys = np.asarray(cols, dtype=np.int64) * self.shape[0] + np.asarray(rows, dtype=np.int64)
        pos = np.searchsorted(self._keys, keys)
        bad = (pos >= self.nnz) | (self._keys[np.minimum(pos, self.nnz - 1)] != keys)
        if bad.any():
            raise SolverError(f"{int(bad.sum())} matrix entries fall outside the QP's fixed "
                              "sparsity pattern", fix="rebuild the problem for the new pattern")
        return pos

    def values(self, M: sp.spmatrix) -> np.ndarray:
        C = sp.coo_matrix(M)
        pos = self.index(C.row, C.col)
        return np.bincount(pos, weights=C.data, minlength=self.nnz)


@dataclass
class QPSolution:
    """One solve: primal ``x``, dual ``y`` (one per row of A), status text, OSQP iterations,
    wall time of the solve call in ms and the objective 1/2 x'Px + q'x."""

    x: np.ndarray
    y: np.ndarray
    status: str
    iterations: int
    solve_ms: float
    objective: float

    @property
    def accurate(self) -> bool:
        return self.status == "solved"


@dataclass
class QPProblem:
    """An OSQP problem with a fixed pattern, updated and re-solved in place.

    Build with :meth:`build`; then per step ``update(q=..., l=..., u=..., Px=..., Ax=...)``,
    optionally ``warm_start(x, y)``, and ``solve()``. ``history`` keeps iterations and
    solve times of every solve."""

    P_pattern: Pattern
    A_pattern: Pattern
    settings: dict
    name: str = "qp"
    history: dict = field(default_factory=lambda: {"iterations": [], "solve_ms": []})

    @staticmethod
    def build(P: sp.spmatrix, q: np.ndarray, A: sp.spmatrix, l: np.ndarray, u: np.ndarray,
              name: str = "qp", *, P_pattern: sp.spmatrix | None = None,
              A_pattern: sp.spmatrix | None = None, **settings) -> "QPProblem":
        """Set the problem up once. ``P`` is symmetric (only its upper triangle is kept) and
        its pattern, like ``A``'s, must contain every entry that later updates will fill:
        include explicit zeros for entries that are zero now but not later, or pass matrices
        whose patterns do as ``P_pattern`` / ``A_pattern`` (their values are not used)."""
        Pu = sp.triu(sp.csc_matrix(P), format="csc")
        Pp = Pattern(sp.triu(sp.csc_matrix(P_pattern), format="csc") if P_pattern is not None
                     else Pu)
        Ap = Pattern(A_pattern if A_pattern is not None else A)
        opts = {**DEFAULT_SETTINGS, **settings}
        qp = QPProblem(P_pattern=Pp, A_pattern=Ap, settings=opts, name=name)
        qp._m = osqp.OSQP()
        Px = Pp.values(Pu) if Pu.nnz else np.zeros(Pp.nnz)
        Ax = Ap.values(A) if A.nnz else np.zeros(Ap.nnz)
        qp.n, qp.m = Pu.shape[0], A.shape[0]
        qp._q = np.asarray(q, dtype=float).copy()
        qp._l = np.asarray(l, dtype=float).copy()
        qp._u = np.asarray(u, dtype=float).copy()
        qp._Px, qp._Ax = Px, Ax
        try:
            qp._m.setup(Pp.matrix(Px), qp._q, Ap.matrix(Ax), qp._l, qp._u, **opts)
        except Exception as exc:  # noqa: BLE001  (osqp raises ValueError / OSQPException)
            raise SolverError(f"{name}: OSQP setup failed: {exc}") from None
        qp._x = np.zeros(qp.n)
        qp._y = np.zeros(qp.m)
        qp._warm: tuple[np.ndarray, np.ndarray] | None = None
        return qp

    # -- in-place updates -----------------------------------------------------------------
    def update(self, *, q: np.ndarray | None = None, l: np.ndarray | None = None,
               u: np.ndarray | None = None, Px: np.ndarray | None = None,
               Ax: np.ndarray | None = None) -> None:
        """Change vectors and/or matrix values (in pattern data order). A change of Px/Ax
        makes OSQP refactorise its KKT matrix on the next solve."""
        kw = {}
        if q is not None:
            self._q = np.asarray(q, dtype=float)
            kw["q"] = self._q
        if l is not None:
            self._l = np.asarray(l, dtype=float)
            kw["l"] = self._l
        if u is not None:
            self._u = np.asarray(u, dtype=float)
            kw["u"] = self._u
        for key, vals, pat in (("Px", Px, self.P_pattern), ("Ax", Ax, self.A_pattern)):
            if vals is None:
                continue
            vals = np.asarray(vals, dtype=float)
            if vals.shape != (pat.nnz,):
                raise SolverError(f"{self.name}: {key} has {vals.size} values, the pattern {pat.nnz}")
            setattr(self, "_" + key, vals)
            kw[key] = vals
        if kw:
            try:
                # straight to the extension (the Python wrapper re-clips the vectors and keeps
                # a derivative cache we do not use); inf bounds are clipped to OSQP_INFTY here
                sv = self._m._solver
                if "q" in kw or "l" in kw or "u" in kw:
                    lk, uk = kw.get("l"), kw.get("u")
                    sv.update_data_vec(q=kw.get("q"),
                                       l=None if lk is None else np.maximum(lk, -_INFTY),
                                       u=None if uk is None else np.minimum(uk, _INFTY))
                if "Px" in kw or "Ax" in kw:
                    sv.update_data_mat(P_x=kw.get("Px"), P_i=None, A_x=kw.get("Ax"), A_i=None)
            except Exception as exc:  # noqa: BLE001
                raise SolverError(f"{self.name}: OSQP update failed: {exc}") from None

    def warm_start(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> None:
        """Start the next solve from primal ``x`` / dual ``y`` (e.g. the shifted previous
        solution); parts not given keep the previous solution."""
        self._warm = (self._x if x is None else np.asarray(x, dtype=float),
                      self._y if y is None else np.asarray(y, dtype=float))

    # -- solving ------------------------------------------------------------------------------
    def solve(self) -> QPSolution:
        """Solve; raise SolverError on infeasible/non-convex/unsolved status."""
        sv = self._m._solver
        if self._warm is not None:
            sv.warm_start(self._warm[0], self._warm[1])
            self._warm = None
        t0 = time.perf_counter()
        sv.solve()
        ms = (time.perf_counter() - t0) * 1e3
        info = sv.info
        st = osqp.SolverStatus(info.status_val)
        it = int(info.iter)
        self.history["iterations"].append(it)
        self.history["solve_ms"].append(ms)
        if st in _BAD:
            raise SolverError(f"{self.name}: OSQP reports the QP {_BAD[st]} after {it} iterations",
                              fix="check the bounds (u_min <= u_max) and that output constraints are soft")
        x = np.array(sv.solution.x, dtype=float)
        y = np.array(sv.solution.y, dtype=float)
        if not np.all(np.isfinite(x)):
            raise SolverError(f"{self.name}: OSQP returned a non-finite solution ({_OK.get(st, st)})")
        self._x, self._y = x, y
        return QPSolution(x=x, y=y, status=_OK[st], iterations=it, solve_ms=ms,
                          objective=float(info.obj_val))

    @property
    def last_solution(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of the last solve (zeros before the first): what a caller shifts to warm-start
        the next one."""
        return self._x, self._y

    @property
    def P(self) -> sp.csc_matrix:
        """Current P (upper triangle)."""
        return self.P_pattern.matrix(self._Px)

    @property
    def A(self) -> sp.csc_matrix:
        return self.A_pattern.matrix(self._Ax)

    @property
    def vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current (q, l, u)."""
        return self._q, self._l, self._u
