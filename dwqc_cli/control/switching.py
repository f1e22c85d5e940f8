"""Soft switching between the controllers of two operational states (thesis ch. 5,
eqs. 5.11-5.15, Algorithm 5.1).

* :func:`ramp_steps`, :func:`ramp_box` — the monotone ramp of a blend step's first move towards
  where the new controller will take the booster.
* :class:`BlendQP` — the QP of a zone while it is softly switched from an old controller to a
  new one: objective ``(1 - w) J_old + w J_new`` with each J evaluated on its own model's
  prediction (eq. 5.14, scenario 1); band constraints of nodes both controllers keep act on the
  blended prediction ``(1 - w) Y_old + w Y_new`` (eq. 5.15, scenario 2: the combined constraint
  of the two models), those of nodes only one controller keeps stay on that controller's
  prediction with their exact-penalty weight scaled by ``1 - w`` (leaving) or ``w`` (joining).
  A controller that is idle (no nodes) contributes only the move penalty. The SETPOINT
  active-booster rows (u >= predicted inflow + margin, soft) are blended the same way when both
  controllers have them. One BlendQP serves one switch of one zone (an old, new pair): its
  OSQP problem is set up at the first blend step and updated in place at the next ones (set up
  again only when the rows change shape, e.g. the active rows of the other controller take
  over at omega = 1/2, or an entry falls outside the pattern).

Units: chlorine and inputs in mg/L; omega in [0, 1].
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from dwqc_cli.control.cooperation import blocks_of
from dwqc_cli.control.zoneqp import ZoneQP, ZoneSolution
from dwqc_cli.errors import SolverError
from dwqc_cli.solver import QPProblem


def ramp_steps(omega: float, steps: int) -> int:
    """Blend-or-engage steps left at blend weight ``omega`` (this one included) of a soft
    switch over ``steps`` blend steps: ``(1 - omega) (steps + 1) + 1``."""
    return max(1, int(round((1.0 - float(omega)) * (steps + 1))) + 1)


def ramp_box(u_prev: np.ndarray, u_new: np.ndarray, omega: float, steps: int,
             share: tuple[float, float] = (0.5, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of a blend step's first move that make the soft switch a monotone ramp from the
    last applied value ``u_prev`` to the new controller's own first move ``u_new`` (the new
    state's QP solved alone at this step): with ``r`` blend-or-engage steps left (this one
    included; ``r = (1 - omega) (Ts + 1) + 1``) the move is between ``share[0]/r`` and
    ``share[1]/r`` of the remaining distance ``u_new - u_prev``. So each booster moves towards
    the new controller only (no dip below both controllers), and when ``u_new`` holds still the
    hard jump ``J`` is split over the Ts + 1 steps: no single step moves more than
    ``(1 - share[0]/(Ts+1)) (1 - share[0]/Ts) ... `` of it — 5J/12 for Ts = 2 and share 1/2 —
    against ``J`` for hard switching. Within the box the blended objective and constraints
    (eqs. 5.14-5.15) choose the move and the whole rest of the plan."""
    r = ramp_steps(omega, steps)
    d = (np.asarray(u_new, float) - np.asarray(u_prev, float)) / r
    a, b = u_prev + share[0] * d, u_prev + share[1] * d
    return np.minimum(a, b), np.maximum(a, b)


class BlendQP:
    """The blended QP of one zone between two controllers (either may be None = idle); see the
    module docstring. ``old``/``new`` are zone QPs on the two states' models for the same
    boosters (same horizon and move blocking); their node sets may differ. Made once per
    switch; :meth:`solve` takes the step's blend weight."""

    def __init__(self, old: ZoneQP | None, new: ZoneQP | None):
        ref = new if new is not None else old
        if ref is None:
            raise ValueError("a blend needs at least one controller")
        self.old, self.new = old, new
        self.ref = ref
        if old is not None and new is not None and (old.H != new.H or old.nb != new.nb
                                                     or list(old.bz) != list(new.bz)
                                                     or not np.array_equal(old.bstart, new.bstart)):
            raise ValueError("blended controllers must share boosters, horizon and move blocking")
        self.H, self.nb, self.Bz = ref.H, ref.nb, ref.Bz
        self.bstart = ref.bstart
        self.bz = ref.bz
        names_o = list(old.zone.nodes) if old is not None else []
        names_n = list(new.zone.nodes) if new is not None else []
        self.nodes = list(dict.fromkeys(names_o + names_n))
        self.io = {n: i for i, n in enumerate(names_o)}
        self.in_ = {n: i for i, n in enumerate(names_n)}
        nv = self.nb * self.Bz
        self._D = (sp.identity(nv) - (sp.diags(np.ones(nv - self.Bz), -self.Bz, shape=(nv, nv))
                                      if self.nb > 1 else sp.csr_matrix((nv, nv)))).tocsr()
        self._on_grid = np.zeros(self.H, dtype=bool)
        self._on_grid[ref.tband] = True
        self._prob: QPProblem | None = None
        self._pushed: tuple | None = None   # (Px, Ax) last sent to OSQP
        self.setups = 0            # OSQP set-ups (1 unless the rows changed shape or pattern)

    # -- the step's data ----------------------------------------------------------------------
    def _parts(self, k0, u_past, bias_old, bias_new, u_others, w):
        parts = []
        for qp, bias, c in ((self.old, bias_old, 1.0 - w), (self.new, bias_new, w)):
            if qp is None:
                parts.append(None)
                continue
            GT, f, tvalid = qp.prediction_terms(k0, u_past, bias, u_others)
            GT = sp.csr_matrix(GT)
            infl = np.asarray(abs(GT).sum(axis=1)).reshape(-1) > 0
            parts.append((qp, GT, f, np.repeat(tvalid, qp.Nz) & infl, c))
        return parts

    def _objective(self, parts, u_past, k0: int = 0):
        """P, q of sum_c c (GT v + f - r)' W (GT v + f - r) + lam |D v - e u_prev|^2 (+ sum_c c
        chlorine' v with the economic objective)."""
        nv = self.nb * self.Bz
        P = sp.csr_matrix((nv, nv))
        q = np.zeros(nv)
        for p in parts:
            if p is None or p[4] <= 0:
                continue
            qp, GT, f, _, c = p
            W = sp.diags(np.tile(qp.w, self.H))
            ref, _ = qp.plan_at(k0)           # the feedforward plan's reference, if any
            r = np.tile(qp.ref, self.H) if ref is None else ref.reshape(-1)
            P = P + 2.0 * c * (GT.T @ W @ GT)
            q += 2.0 * c * (GT.T @ (W @ (f - r)))
            cq = qp.chlorine_q(k0)
            if cq is not None and cq.size == nv:
                q += c * cq
        lam = float(self.ref.s.du_weight)
        e0 = np.zeros(nv)
        e0[:self.Bz] = u_past[-1, self.bz]
        P = P + 2.0 * lam * (self._D.T @ self._D) + 1e-8 * sp.identity(nv)
        q += -2.0 * lam * (self._D.T @ e0)
        return P, q

    def _band_rows(self, parts, w):
        """Band rows on the union of nodes, on the zone QPs' band steps, each
        Y_row = sum_s a_s (GT_s v + f_s); rows no decision influences (or past the model's
        steps) are kept with infinite bounds, so the layout is the same at every step."""
        H, nv = self.H, self.nb * self.Bz
        grid = np.nonzero(self._on_grid)[0]
        rows_M, rows_c, lo_rows, hi_rows, pen = [], [], [], [], []
        for node in self.nodes:
            po = parts[0] if (parts[0] is not None and node in self.io) else None
            pn = parts[1] if (parts[1] is not None and node in self.in_) else None
            if po is not None and pn is not None:
                a_o, a_n, weight = 1.0 - w, w, 1.0
            elif po is not None:
                a_o, a_n, weight = 1.0, 0.0, 1.0 - w
            else:
                a_o, a_n, weight = 0.0, 1.0, w
            M = sp.csr_matrix((H, nv))
            cvec = np.zeros(H)
            valid = np.zeros(H, dtype=bool)
            lo_t = hi_t = 0.0
            for p, idx, a in ((po, self.io, a_o), (pn, self.in_, a_n)):
                if p is None or a == 0.0:
                    continue
                qp, GT, f, vrow, _ = p
                j = idx[node]
                sel = np.arange(H) * qp.Nz + j
                M = M + a * GT[sel]
                cvec += a * f[sel]
                valid |= vrow[sel]
                lo_t, hi_t = qp.lo_t[j], qp.hi_t[j]
            on = valid[grid] & (weight > 1e-12)
            rows_M.append(M[grid])
            rows_c.append(cvec[grid])
            lo_rows.append(np.where(on, lo_t, -np.inf))
            hi_rows.append(np.where(on, hi_t, np.inf))
            pen.append(np.where(on, weight, 0.0))
        if not rows_M:
            z = np.zeros(0)
            return sp.csr_matrix((0, nv)), z, z, z, z
        return (sp.vstack(rows_M, format="csr"), np.concatenate(rows_c), np.concatenate(lo_rows),
                np.concatenate(hi_rows), np.concatenate(pen))

    def _active_rows(self, k0, u_past, u_others, w):
        """SETPOINT active-booster rows u_b >= inflow_b + margin (soft), blended like the band
        rows, (1 - w) rows_old + w rows_new, when both controllers have them (eq. 5.15); when
        their active boosters differ, those of the controller with the larger weight."""
        H, Bz, nv = self.H, self.Bz, self.nb * self.Bz
        act_parts = []
        for qp, c in ((self.old, 1.0 - w), (self.new, w)):
            if qp is None or not getattr(qp, "Na", 0) or c <= 0:
                continue
            ib = qp.inf
            gi, known_i = ib.assemble(k0, u_past, u_others)
            Gi = sp.csr_matrix((gi, (ib.pattern_rows, ib.pattern_cols)), shape=(H * qp.Na, nv))
            fidx = np.clip(np.arange(k0 + 1, k0 + H + 1), 0, qp.model.n_steps - 1)
            ifree = (qp.model.inflow_free[fidx][:, qp.act_global].reshape(-1)
                     if qp.model.inflow_free is not None else 0.0)
            i = np.repeat(np.arange(H), qp.Na)
            aa = np.tile(np.arange(qp.Na), H)
            E = sp.csr_matrix((np.ones(H * qp.Na), (i * qp.Na + aa, qp.blk[i] * Bz + qp.act_local[aa])),
                              shape=(H * qp.Na, nv))
            on_act = np.zeros(H, dtype=bool)
            on_act[qp.tact] = True
            tv = np.repeat((np.arange(k0 + 1, k0 + H + 1) <= qp.model.n_steps - 1) & on_act, qp.Na)
            act_parts.append((tuple(qp.act_local), (E - Gi).tocsr(), ifree + known_i, tv, c, on_act))
        if len(act_parts) == 2 and act_parts[0][0] != act_parts[1][0]:
            act_parts = [max(act_parts, key=lambda p: p[4])]
        if not act_parts:
            return None
        tot = sum(p[4] for p in act_parts)
        Ma = sum((p[4] / tot) * p[1] for p in act_parts)
        fa = sum((p[4] / tot) * p[2] for p in act_parts)
        grid = np.repeat(act_parts[0][5], len(act_parts[0][0]))
        tv = act_parts[0][3]
        for p in act_parts[1:]:
            tv = tv & p[3]
        la = np.where(tv[grid], fa[grid] + self.ref.s.active_margin, -np.inf)
        return Ma[grid], la, np.where(tv[grid], 1.0, 0.0)

    # -- set up once, update after --------------------------------------------------------------
    def _push(self, P, q, A, l, u):
        """Update the OSQP problem with the step's data, or set it up (first use, rows of
        another shape, or an entry outside the pattern: the union of the patterns so far is
        kept). P and A depend on the step only (not on the others' plans), so the sweeps of one
        step update q, l, u alone and OSQP keeps its factorisation."""
        prob = self._prob
        if prob is not None and prob.A_pattern.shape == A.shape:
            try:
                Px = prob.P_pattern.values(sp.triu(sp.csc_matrix(P)))
                Ax = prob.A_pattern.values(A)
            except SolverError:          # an entry outside the pattern: set up on the union
                pat_P = abs(prob.P_pattern.matrix()) + abs(P)
                pat_A = abs(prob.A_pattern.matrix()) + abs(A)
            else:
                last = self._pushed
                if last is not None and np.array_equal(last[0], Px) and np.array_equal(last[1], Ax):
                    prob.update(q=q, l=l, u=u)
                else:
                    prob.update(q=q, l=l, u=u, Px=Px, Ax=Ax)
                    self._pushed = (Px, Ax)
                return prob
        else:
            pat_P, pat_A = P, A
        # the whole diagonal (slack weights may be zero at this step, not at the next)
        pat_P = abs(pat_P) + sp.identity(P.shape[0])
        st = self.ref.s
        self._prob = QPProblem.build(P, q, A, l, u, name=f"blend:{self.ref.name}",
                                     P_pattern=abs(pat_P), A_pattern=abs(pat_A),
                                     **(st.solver or {}))
        self._pushed = None
        self.setups += 1
        return self._prob

    def solve(self, k0: int, u_past: np.ndarray, bias_old: np.ndarray | None,
              bias_new: np.ndarray | None, u_others: np.ndarray, omega: float,
              first_box: tuple[np.ndarray, np.ndarray] | None = None) -> ZoneSolution:
        """The blend step at weight ``omega`` in (0, 1). ``first_box`` (lo, hi) (Bz,): bounds of
        the first move block of each booster (the monotone ramp of :func:`ramp_box`),
        intersected with the input bounds."""
        w, nb, Bz = float(omega), self.nb, self.Bz
        nv = nb * Bz
        st = self.ref.s
        rho, rho2 = float(st.slack_penalty), float(st.slack_quadratic)
        parts = self._parts(k0, u_past, bias_old, bias_new, u_others, w)
        P, q = self._objective(parts, u_past, k0)
        M, cv, lo_r, hi_r, wr = self._band_rows(parts, w)
        act = self._active_rows(k0, u_past, u_others, w)
        if act is not None:
            Ma, la, wa = act
            M = sp.vstack([M, Ma], format="csr") if M.shape[0] else Ma
            cv = np.concatenate([cv, np.zeros(Ma.shape[0])])
            lo_r = np.concatenate([lo_r, la])
            hi_r = np.concatenate([hi_r, np.full(Ma.shape[0], np.inf)])
            wr = np.concatenate([wr, wa])
        nr = M.shape[0]
        # x = [v | s]; rows: M v + s >= lo - c ; M v - s <= hi - c ; v in box ; s >= 0
        Pfull = sp.block_diag([P, sp.diags(2.0 * rho2 * wr) if nr else sp.csr_matrix((0, 0))],
                              format="csc")
        qfull = np.concatenate([q, rho * wr])
        I_s = sp.identity(nr, format="csr")
        A = sp.vstack([sp.hstack([M, I_s]), sp.hstack([M, -I_s]),
                       sp.hstack([sp.identity(nv), sp.csr_matrix((nv, nr))]),
                       sp.hstack([sp.csr_matrix((nr, nv)), I_s])], format="csc")
        inf = np.inf
        umin = np.tile(self.ref._u_min, nb)
        umax = np.tile(self.ref._u_max, nb)
        if first_box is not None:
            lo_b = np.clip(np.asarray(first_box[0], float), self.ref._u_min, self.ref._u_max)
            hi_b = np.clip(np.asarray(first_box[1], float), self.ref._u_min, self.ref._u_max)
            umin[:Bz], umax[:Bz] = np.minimum(lo_b, hi_b), np.maximum(lo_b, hi_b)
        l = np.concatenate([lo_r - cv, np.full(nr, -inf), umin, np.zeros(nr)])
        # a row kept only for the layout (weight 0, infinite bounds) has its slack pinned at 0
        u = np.concatenate([np.full(nr, inf), hi_r - cv, umax, np.where(wr > 0, inf, 0.0)])
        prob = self._push(Pfull, qfull, A, l, u)
        # start from the zone's current plan (the iterate it is part of), slacks at zero
        x0 = np.zeros(nv + nr)
        x0[:nv] = np.clip(blocks_of(u_others[:, self.bz], self),
                          np.tile(self.ref._u_min, nb), np.tile(self.ref._u_max, nb))
        if first_box is not None:
            x0[:Bz] = np.clip(x0[:Bz], umin[:Bz], umax[:Bz])
        prob.warm_start(x0, np.zeros(A.shape[0]))
        sol = prob.solve()
        v = sol.x[:nv].reshape(nb, Bz)
        U = np.clip(v[self.ref.blk], self.ref._u_min, self.ref._u_max)
        s = np.maximum(sol.x[nv:], 0.0)
        slack = np.zeros((self.H, max(len(self.nodes), 1)))
        if nr:
            slack[0, 0] = float(s.max())
        return ZoneSolution(u_now=U[0].copy(), U=U, Y=np.zeros((self.H, len(self.nodes))),
                            slack=slack, active_slack=np.zeros((self.H, 0)), qp=sol)
