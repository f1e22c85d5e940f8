"""The identified chlorine model of one operational state — the contract between the
identification stage (which fills it) and the controllers (which use it).

For monitored node n at control step k (t = k * control_step_s from the start of the run):

    y_n(k) = sum_b sum_{d in I_nb(k)} theta_nbd(k) * u_b(k - d) + f_n(k)        (thesis 3.24-3.27)

u_b(j) is booster b's value applied over step j ([t_j, t_j+1)): for SETPOINT boosters the
concentration leaving the booster, for FLOWPACED/MASS the added dose, mg/L. f_n(k) is the free
response (reservoirs, tanks, uncontrolled sources, initial water). Parameters come as a nominal
value (Chebyshev centre of the set-membership box) and the box [theta_lo, theta_hi]; the free
response likewise [free_lo, free_hi], which also carries the calibrated output-error bound
(``output_error``, thesis 3.7.2), so ``prediction(which='lo'/'hi')`` bounds what EPANET does,
not only what the parameters do. For inputs of either sign use :meth:`prediction_interval`.

SETPOINT boosters make the plant piecewise linear: the outlet is max(u_b, inflow_b). The model
holds a linear prediction of each SETPOINT booster's inflow in the same form (``inflow_*``,
rows = boosters), so a controller can keep u_b >= inflow_b + margin and stay on the linear piece.

Terms are stored sparse (COO): one entry per (k, row, b, d). Everything is 0-based; k runs over
0 .. n_steps-1, and n_steps covers the run plus the prediction horizon.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True, eq=False)
class Terms:
    """Sparse time-varying impulse-response terms: value[e] multiplies u[b[e]](k[e] - d[e]) in
    output row[e] at step k[e]."""

    k: np.ndarray      # (E,) int
    row: np.ndarray    # (E,) int, output index (monitored node, or booster for inflow terms)
    b: np.ndarray      # (E,) int, booster index
    d: np.ndarray      # (E,) int >= 0, delay in control steps
    nominal: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @staticmethod
    def empty() -> "Terms":
        z = np.zeros(0, dtype=np.int64)
        f = np.zeros(0)
        return Terms(z, z, z, z, f, f, f)

    def __len__(self) -> int:
        return int(self.k.size)

    @staticmethod
    def from_kernel(kernel_terms, rel_width: float = 0.0) -> "Terms":
        """A path kernel's terms (:class:`dwqc_cli.partition.KernelTerms`) as model terms
        indexed by output step, boxes +/- ``rel_width`` x nominal: a prior for identification."""
        t = kernel_terms
        o = np.lexsort((t.d, t.b, t.row, t.out_step))
        nom = t.coef[o]
        return Terms(k=t.out_step[o], row=t.row[o], b=t.b[o], d=t.d[o], nominal=nom,
                     lo=nom * (1 - rel_width), hi=nom * (1 + rel_width))

    def sorted_by_k(self) -> "Terms":
        o = np.argsort(self.k, kind="stable")
        return Terms(*(a[o] for a in (self.k, self.row, self.b, self.d, self.nominal, self.lo, self.hi)))


@dataclass(frozen=True, eq=False)
class StateModel:
    """Identified model of one operational state (see module docstring)."""

    state: str
    boosters: tuple[str, ...]
    booster_types: tuple[str, ...]
    nodes: tuple[str, ...]
    control_step_s: float
    n_steps: int
    terms: Terms
    free: np.ndarray            # (n_steps, N) nominal free response, mg/L
    free_lo: np.ndarray         # (n_steps, N)
    free_hi: np.ndarray         # (n_steps, N)
    inflow_terms: Terms = field(default_factory=Terms.empty)   # rows = boosters
    inflow_free: np.ndarray | None = None                      # (n_steps, B)
    metadata: dict = field(default_factory=dict)
    # calibrated output-error bound (n_steps, N), mg/L, ALREADY INCLUDED in free_lo/free_hi
    # (informational; None for models saved before it existed)
    output_error: np.ndarray | None = None

    @property
    def n_outputs(self) -> int:
        return len(self.nodes)

    @property
    def n_inputs(self) -> int:
        return len(self.boosters)

    # -- prediction ----------------------------------------------------------------------------
    def _predict_terms(self, terms: Terms, values: np.ndarray, free: np.ndarray, k0: int, H: int,
                       u_past: np.ndarray, n_rows: int) -> tuple[sp.csr_matrix, np.ndarray]:
        B = self.n_inputs
        sel = (terms.k >= k0 + 1) & (terms.k <= k0 + H)
        k, row, b, d, v = terms.k[sel], terms.row[sel], terms.b[sel], terms.d[sel], values[sel]
        j = k - d  # input time index
        ytime = k - (k0 + 1)
        f = free[np.clip(np.arange(k0 + 1, k0 + H + 1), 0, self.n_steps - 1)].copy()
        future = j >= k0
        # decision part: U = [u(k0), ..., u(k0+H-1)] time-major
        G = sp.csr_matrix((v[future], (ytime[future] * n_rows + row[future],
                                       (j[future] - k0) * B + b[future])),
                          shape=(H * n_rows, H * B))
        # past part: known inputs, u_past[i] = u(i) for i < k0 (rows beyond are ignored)
        past = ~future
        if past.any():
            jp = j[past]
            up = np.zeros(past.sum())
            ok = (jp >= 0) & (jp < len(u_past))
            up[ok] = u_past[jp[ok], b[past][ok]]
            np.add.at(f, (ytime[past], row[past]), v[past] * up)
        return G, f.reshape(-1)

    def prediction(self, k0: int, horizon: int, u_past: np.ndarray, which: str = "nominal"
                   ) -> tuple[sp.csr_matrix, np.ndarray]:
        """Y = G @ U + f for Y = [y(k0+1), ..., y(k0+H)] (time-major, H*N) and decisions
        U = [u(k0), ..., u(k0+H-1)] (time-major, H*B). ``u_past`` (k0, B) holds the inputs
        applied before k0. ``which``: 'nominal', 'lo' or 'hi' parameter values (the free
        response follows the same choice)."""
        vals = {"nominal": self.terms.nominal, "lo": self.terms.lo, "hi": self.terms.hi}[which]
        free = {"nominal": self.free, "lo": self.free_lo, "hi": self.free_hi}[which]
        return self._predict_terms(self.terms, vals, free, k0, horizon, u_past, self.n_outputs)

    def prediction_interval(self, k0: int, horizon: int, u_past: np.ndarray, U: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
        """Numeric interval [Y_lo, Y_hi] (each H*N, time-major) the parameter boxes predict for
        decisions ``U`` (H*B or (H, B)) and past inputs ``u_past``: each term contributes the
        smaller/larger of lo*u and hi*u, so inputs of either sign are handled; the free response
        contributes [free_lo, free_hi] (which include the calibrated output-error bound)."""
        U = np.asarray(U, dtype=float).reshape(-1)
        up = np.asarray(u_past, dtype=float)
        Up, Un = np.maximum(U, 0.0), np.minimum(U, 0.0)
        pp, pn = np.maximum(up, 0.0), np.minimum(up, 0.0)
        zero = np.zeros_like(self.free)
        t = self.terms
        G_lo, f_lo = self._predict_terms(t, t.lo, self.free_lo, k0, horizon, pp, self.n_outputs)
        G_hi, f_hi = self._predict_terms(t, t.hi, self.free_hi, k0, horizon, pp, self.n_outputs)
        _, fn_lo = self._predict_terms(t, t.hi, zero, k0, horizon, pn, self.n_outputs)
        _, fn_hi = self._predict_terms(t, t.lo, zero, k0, horizon, pn, self.n_outputs)
        y_lo = G_lo @ Up + G_hi @ Un + f_lo + fn_lo
        y_hi = G_hi @ Up + G_lo @ Un + f_hi + fn_hi
        return np.minimum(y_lo, y_hi), np.maximum(y_lo, y_hi)

    def inflow_prediction(self, k0: int, horizon: int, u_past: np.ndarray
                          ) -> tuple[sp.csr_matrix, np.ndarray]:
        """Predicted inflow concentration at each booster, same layout as :meth:`prediction`
        with B rows per step (meaningful for SETPOINT boosters; zero rows elsewhere)."""
        free = self.inflow_free if self.inflow_free is not None else np.zeros(
            (self.n_steps, self.n_inputs))
        return self._predict_terms(self.inflow_terms, self.inflow_terms.nominal, free, k0, horizon,
                                   u_past, self.n_inputs)

    def simulate(self, u: np.ndarray, which: str = "nominal") -> np.ndarray:
        """Outputs y(k) for k = 0..len(u) given the whole input sequence u (K, B); row 0 is the
        free response at k = 0."""
        K = u.shape[0]
        G, f = self.prediction(0, min(K, self.n_steps - 1), np.zeros((0, self.n_inputs)), which)
        H = min(K, self.n_steps - 1)
        y = (G @ u[:H].reshape(-1) + f).reshape(H, self.n_outputs)
        free0 = {"nominal": self.free, "lo": self.free_lo, "hi": self.free_hi}[which][0]
        return np.vstack([free0, y])

    def content_sha256(self) -> str:
        """sha256 of everything the model predicts with (terms, free responses, inflow model,
        names, step): the key caches of results computed from it are built on."""
        import hashlib
        h = hashlib.sha256()
        for t in (self.terms, self.inflow_terms):
            for arr in (t.k, t.row, t.b, t.d, t.nominal, t.lo, t.hi):
                h.update(np.ascontiguousarray(arr).tobytes())
        for arr in (self.free, self.free_lo, self.free_hi, self.inflow_free):
            if arr is not None:
                h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr((self.state, self.boosters, self.booster_types, self.nodes,
                       self.control_step_s, self.n_steps)).encode())
        return h.hexdigest()

    # -- persistence -------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write ``<path>.npz`` (arrays) and ``<path>.json`` (metadata) deterministically."""
        from dwqc_cli.io import atomic_write_bytes, atomic_write_text
        from dwqc_cli.io.jsonsafe import strict_json
        import io
        path = Path(path)
        arrays = {"free": self.free, "free_lo": self.free_lo, "free_hi": self.free_hi}
        for prefix, t in (("t_", self.terms), ("i_", self.inflow_terms)):
            for name in ("k", "row", "b", "d", "nominal", "lo", "hi"):
                arrays[prefix + name] = getattr(t, name)
        if self.inflow_free is not None:
            arrays["inflow_free"] = self.inflow_free
        if self.output_error is not None:
            arrays["output_error"] = self.output_error
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write_bytes(path.with_suffix(".npz"), buf.getvalue())
        meta = {"state": self.state, "boosters": list(self.boosters),
                "booster_types": list(self.booster_types), "nodes": list(self.nodes),
                "control_step_s": self.control_step_s, "n_steps": self.n_steps,
                "metadata": self.metadata}
        atomic_write_text(path.with_suffix(".json"), strict_json(meta, indent=2, sort_keys=True) + "\n")

    @staticmethod
    def load(path: str | Path) -> "StateModel":
        path = Path(path)
        meta = json.loads(path.with_suffix(".json").read_text())
        z = np.load(path.with_suffix(".npz"))

        def terms(prefix: str) -> Terms:
            return Terms(*(z[prefix + n] for n in ("k", "row", "b", "d", "nominal", "lo", "hi")))

        return StateModel(state=meta["state"], boosters=tuple(meta["boosters"]),
                          booster_types=tuple(meta["booster_types"]), nodes=tuple(meta["nodes"]),
                          control_step_s=meta["control_step_s"], n_steps=meta["n_steps"],
                          terms=terms("t_"), free=z["free"], free_lo=z["free_lo"],
                          free_hi=z["free_hi"], inflow_terms=terms("i_"),
                          inflow_free=z["inflow_free"] if "inflow_free" in z else None,
                          metadata=meta["metadata"],
                          output_error=z["output_error"] if "output_error" in z else None)
