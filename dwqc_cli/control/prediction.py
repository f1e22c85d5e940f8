"""Prediction matrices of the identified models (used by every model-based controller).

The models are time-varying impulse responses (:class:`dwqc_cli.identify.model.Terms`):
``y_n(m) = free_n(m) + sum coef * u_b(m - d)``. :class:`PredictionTerms` restricts them to
some output rows (monitored nodes, or SETPOINT boosters' inflow) and splits them, over a
prediction horizon of H control steps from step k0, into

* the decision part, on the moves of the controller's own boosters (blocked moves, see
  :func:`block_starts`): the values of G T in ``Y = G T v + known`` on a fixed sparsity pattern;
* the known part: past inputs and the other boosters' planned inputs.

``PredictionTerms.for_outputs(model)`` is the one-step predictor of every output (what the
output-bias estimate of :mod:`dwqc_cli.control.estimation` compares with the measurements).
Units: chlorine in mg/L, steps in control steps; u_b(k) is what booster b applies over
[k dt, (k + 1) dt).
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.identify.model import Terms


def block_starts(control_horizon: int, blocking: int, head_blocking: int = 0,
                 head_steps: int = 0) -> np.ndarray:
    """First horizon step of each free move: moves of ``head_blocking`` steps over the first
    ``head_steps`` (a finer head, where the next decisions are made), then of ``blocking``
    steps up to the control horizon; the last move is held to the end of the horizon."""
    Hc, m = max(1, int(control_horizon)), max(1, int(blocking))
    starts = []
    t = 0
    if head_blocking > 0 and head_steps > 0:
        hb = int(head_blocking)
        while t < min(int(head_steps), Hc):
            starts.append(t)
            t += hb
    while t < Hc:
        starts.append(t)
        t += m
    return np.array(starts, dtype=np.int64)


class PredictionTerms:
    """Time-varying impulse-response terms restricted to some output rows, split into the
    decision part (columns = the zone's boosters, blocked) and the known part (past inputs,
    other boosters). Precomputes, per (row, booster, delay) triple and horizon index i, the
    position of the term in the fixed pattern of G T, so that each step is a gather and a
    bincount."""

    def __init__(self, terms: Terms, rows: np.ndarray, own: np.ndarray, n_boosters: int,
                 H: int, blk: np.ndarray, nb: int, prune: float = 0.0):
        row_map = -np.ones(int(max(terms.row.max(initial=-1), rows.max(initial=-1))) + 1, dtype=np.int64)
        row_map[rows] = np.arange(rows.size)
        own_map = -np.ones(n_boosters, dtype=np.int64)
        own_map[own] = np.arange(own.size)
        keep = np.zeros(terms.k.size, dtype=bool)
        ok = terms.row < row_map.size
        keep[ok] = row_map[terms.row[ok]] >= 0
        o = np.argsort(terms.k[keep], kind="stable")
        self.k = terms.k[keep][o].astype(np.int64)
        self.r = row_map[terms.row[keep][o]]                # local row
        self.b = terms.b[keep][o].astype(np.int64)          # global booster
        self.d = terms.d[keep][o].astype(np.int64)
        self.nominal = terms.nominal[keep][o].astype(float)
        self.lo = terms.lo[keep][o].astype(float)
        self.hi = terms.hi[keep][o].astype(float)
        self.bl = own_map[self.b]                            # local booster or -1
        self.R, self.Bz, self.H, self.nb = rows.size, own.size, H, nb
        self.blk = blk
        # triples of the decision part
        # decision terms; |theta| < prune stay in the known part (evaluated at the planned /
        # last inputs), which keeps G's entries within a few decades (OSQP's conditioning)
        mine = (self.bl >= 0) & (np.abs(self.nominal) >= prune)
        # unique (row, booster, delay) triples via one int64 key (np.unique(axis=0) is slow)
        dmax = int(self.d.max(initial=0)) + 1
        tkey = (self.r[mine] * max(self.Bz, 1) + self.bl[mine]) * dmax + self.d[mine]
        if tkey.size:
            ukey, inv = np.unique(tkey, return_inverse=True)
            utrip = np.stack([ukey // dmax // max(self.Bz, 1), (ukey // dmax) % max(self.Bz, 1),
                              ukey % dmax], axis=1)
        else:
            utrip, inv = np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
        self.trip_of = -np.ones(self.k.size, dtype=np.int64)
        self.trip_of[mine] = inv.reshape(-1)
        # pattern: for each triple and i in [0, H): jrel = i + 1 - d must be in [0, H)
        T = utrip.shape[0]
        i = np.arange(H)
        jrel = i[None, :] + 1 - utrip[:, 2:3]                # (T, H)
        valid = (jrel >= 0) & (jrel < H)
        rows_p = i[None, :] * self.R + utrip[:, 0:1]
        cols_p = self.blk[np.clip(jrel, 0, H - 1)] * self.Bz + utrip[:, 1:2]
        keys = np.where(valid, cols_p.astype(np.int64) * (H * self.R) + rows_p, -1)
        ukeys = np.unique(keys[valid])
        self.pattern_rows = (ukeys % (H * self.R)).astype(np.int64)
        self.pattern_cols = (ukeys // (H * self.R)).astype(np.int64)
        pos = np.searchsorted(ukeys, np.where(valid, keys, 0))
        self.table = np.where(valid, pos, -1).reshape(T, H)  # (triple, i) -> pattern index
        self._table_flat = self.table.reshape(-1)            # (triple * H + i): one 1-D take
        self.nnz = ukeys.size
        self._kstarts = None
        # per-term constants of :meth:`_prepare` (one subtraction per step instead of rebuilding
        # the horizon index, input step and row from k, d and r every step)
        self._j = self.k - self.d                                    # input step of the term
        self._own = self.trip_of >= 0
        self._tbase = np.where(self._own, self.trip_of, 0) * H + self.k   # - (k0 + 1): table index
        self._rowk = self.k * self.R + self.r                        # - (k0 + 1) * R: output row

    @classmethod
    def for_outputs(cls, terms: Terms, n_rows: int, n_boosters: int) -> "PredictionTerms":
        """Every output row, no decision part, a one-step horizon: the model's one-step
        predictor (:meth:`one_step`)."""
        return cls(terms, np.arange(n_rows), np.zeros(0, dtype=np.int64), n_boosters, 1,
                   np.zeros(1, dtype=np.int64), 1)

    def span(self, k_lo: int, k_hi: int) -> slice:
        """Terms with k in [k_lo, k_hi] (the terms are sorted by k: a table of where each k
        starts, built once, instead of two binary searches per call)."""
        ks = self._kstarts
        if ks is None:
            ks = self._kstarts = np.searchsorted(
                self.k, np.arange(int(self.k.max(initial=-1)) + 2), side="left").tolist()
        if self.k.size and self.k[0] < 0:      # not a control-step index: search
            return slice(int(np.searchsorted(self.k, k_lo, side="left")),
                         int(np.searchsorted(self.k, k_hi, side="right")))
        n = len(ks) - 1
        a = ks[min(max(k_lo, 0), n)]
        b = ks[min(max(k_hi + 1, 0), n)]
        return slice(a, b)

    def _prepare(self, k0: int, u_past: np.ndarray, values: np.ndarray | None) -> dict:
        """Everything of :meth:`assemble` at step k0 that does not depend on the planned
        inputs: the G T values, the known terms' rows, weights and (past) input values, and
        the positions/booster/step of the terms on the planned inputs."""
        H, R = self.H, self.R
        sl = self.span(k0 + 1, k0 + H)
        v = (self.nominal if values is None else values)[sl]
        j = self._j[sl]
        jrel = j - k0
        ahead = jrel < H
        mine = self._own[sl] & (jrel >= 0) & ahead
        # index arrays, not boolean masks: each selects several arrays (one take each)
        im = np.flatnonzero(mine)
        pos = self._table_flat.take(self._tbase[sl].take(im) - (k0 + 1))
        gvals = np.bincount(pos, weights=v.take(im), minlength=self.nnz)
        ik = np.flatnonzero(~mine & ahead)
        kr = self._rowk[sl].take(ik) - (k0 + 1) * R
        jk, bk = j.take(ik), self.b[sl].take(ik)
        past = jk < k0
        # past inputs: u_past[j, b] where 0 <= j < len(u_past) (else 0); the others are the
        # planned inputs, filled in by assemble
        okp = past & (jk >= 0) & (jk < len(u_past))
        uval = np.zeros(jk.size)
        io = np.flatnonzero(okp)
        if io.size:
            uval[io] = u_past[jk.take(io), bk.take(io)]
        fut = np.flatnonzero(~past)
        return {"g": gvals, "kr": kr, "vk": v.take(ik), "uval": uval,
                "fut": fut if fut.size else None,
                "jr": jk.take(fut) - k0, "bf": bk.take(fut)}

    def assemble(self, k0: int, u_past: np.ndarray, u_future_other: np.ndarray | None,
                 values: np.ndarray | None = None, prep: dict | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(G T values on the pattern, known contribution (H*R,)) for Y = [y(k0+1..k0+H)].
        ``u_past[j]`` = input applied at step j < k0 (all boosters); ``u_future_other[jrel]``
        = planned inputs of all boosters from k0 on (only columns not in the zone are used;
        None = hold the last past input). ``prep``: :meth:`_prepare` of the same step, inputs
        and values (reused across calls that only change ``u_future_other``)."""
        H, R = self.H, self.R
        if prep is None:
            prep = self._prepare(k0, u_past, values)
        uval = prep["uval"]
        fut = prep["fut"]
        if fut is not None:
            uval = uval.copy()
            if u_future_other is not None:
                uval[fut] = u_future_other[np.minimum(prep["jr"], len(u_future_other) - 1), prep["bf"]]
            elif len(u_past):
                uval[fut] = u_past[-1, prep["bf"]]
        known_vals = np.bincount(prep["kr"], weights=prep["vk"] * uval, minlength=H * R)
        return prep["g"], known_vals

    def one_step(self, k: int, u_past: np.ndarray) -> np.ndarray:
        """Sum of terms at step k from the applied inputs (k-d < len(u_past)), per local row."""
        sl = self.span(k, k)
        j = self.k[sl] - self.d[sl]
        ok = (j >= 0) & (j < len(u_past))
        out = np.zeros(self.R)
        np.add.at(out, self.r[sl][ok], self.nominal[sl][ok] * u_past[j[ok], self.b[sl][ok]])
        return out
