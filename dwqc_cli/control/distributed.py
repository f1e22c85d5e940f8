"""Cooperative distributed RFMPC pieces (thesis 4.3.2, eq. 4.27) and the soft-switching QP
(chapter 5, eqs. 5.11-5.15), on top of the zone QPs of :mod:`dwqc_cli.control.zoneqp`.

* :func:`cooperate` — cooperative iterations of the agents. Each agent's QP covers every
  monitored node its boosters influence (its part of the global objective: the other nodes do
  not depend on its inputs), with the other agents' latest trajectories fixed. Agents are
  swept by flow level (:func:`flow_levels`: upstream agents, whose chlorine reaches a
  downstream SETPOINT booster's inflow, first — Gauss-Seidel across levels, Jacobi within a
  level); the new iterate of agent i is the convex combination ``(1 - a_i) U_i^c + a_i U_i*``
  (``a_i`` the relaxation when i shares a node with another agent of its level, else 1),
  until ``max |U_i* - U_i^c| <= tolerance`` for every agent or the iteration cap. Every
  iterate stays within the input bounds (convex combination of points of a box).
* :class:`BlendQP` — the QP of a zone while it is softly switched from an old controller to a
  new one: objective ``(1 - w) J_old + w J_new`` with each J evaluated on its own model's
  prediction (eq. 5.14, scenario 1); band constraints of nodes both controllers keep act on the
  blended prediction ``(1 - w) Y_old + w Y_new`` (eq. 5.15, scenario 2: the combined constraint
  of the two models), those of nodes only one controller keeps stay on that controller's
  prediction with their exact-penalty weight scaled by ``1 - w`` (leaving) or ``w`` (joining).
  A controller that is idle (no nodes) contributes only the move penalty. Built fresh at each
  use (only the Ts blend steps of a switch need it). The SETPOINT active-booster rows
  (u >= predicted inflow + margin, soft) are blended the same way when both controllers have
  them.
* :func:`global_cost` — the centralised zone QP's own objective (tracking + moves + input
  reference + exact and quadratic slack penalties) at any plan of all boosters; used to
  compare the distributed answer with the centralised one at the same step.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from dwqc_cli.control.zoneqp import ZoneQP, ZoneSolution
from dwqc_cli.solver import QPProblem


def blocks_of(U: np.ndarray, qp: ZoneQP) -> np.ndarray:
    """The free moves v (nb*Bz) of a zone QP that reproduce the plan U (H, Bz) at block starts."""
    return U[np.minimum(qp.bstart, qp.H - 1)].reshape(-1)


def predict(qp: ZoneQP, k0: int, u_past: np.ndarray, bias: np.ndarray | None,
            plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Y (H, Nz), valid rows (H*Nz,) that some decision influences) of the zone's nodes for a
    plan of all boosters (H, B)."""
    GT, f, tvalid = qp.prediction_terms(k0, u_past, bias, plan)
    v = blocks_of(plan[:, qp.bz], qp)
    infl = np.asarray(abs(GT).sum(axis=1)).reshape(-1) > 0
    valid = np.repeat(tvalid, qp.Nz) & infl
    return (GT @ v + f).reshape(qp.H, qp.Nz), valid


def global_cost(central: ZoneQP, k0: int, u_past: np.ndarray, bias: np.ndarray | None,
                plan: np.ndarray, slack_penalty: float | None = None) -> float:
    """The centralised zone QP's own objective at a plan (H, B) of all boosters, constants
    included, with the slacks at their smallest feasible values: sum w (Y - r)^2 over the
    horizon + lam sum over blocks (v_blk - v_blk-1)^2 + u_weight sum (v - u_nominal)^2 +
    rho s + rho2 s^2 per node and slack block (s = the largest tightened-band violation on the
    QP's band steps and constrained rows) + rho_a sa + rho2 sa^2 for the SETPOINT active rows.
    The centralised optimum minimises exactly this, so cost(plan) / cost(centralised plan)
    >= 1 up to solver tolerance. ``slack_penalty`` overrides rho (default: the QP's)."""
    st = central.s
    rho = float(st.slack_penalty if slack_penalty is None else slack_penalty)
    rho2 = float(st.slack_quadratic)
    Y, valid = predict(central, k0, u_past, bias, plan)
    v = blocks_of(plan[:, central.bz], central).reshape(central.nb, central.Bz)
    u_prev = u_past[-1, central.bz] if len(u_past) else central._u_min
    e = Y - central.ref[None, :]
    dv = np.diff(np.vstack([u_prev[None, :], v]), axis=0)
    cost = float((central.w[None, :] * e ** 2).sum() + float(st.du_weight) * (dv ** 2).sum())
    if st.u_weight:
        cost += float(st.u_weight) * float(((v - central._u_nom[None, :]) ** 2).sum())
    tb = central.tband
    Yb = Y[tb]
    viol = np.maximum(np.maximum(central.lo_t[None, :] - Yb, Yb - central.hi_t[None, :]), 0.0)
    viol = np.where(valid.reshape(central.H, central.Nz)[tb], viol, 0.0)
    per_block = np.zeros((central.ns, central.Nz))
    np.maximum.at(per_block, central.sblk[tb], viol)
    cost += rho * float(per_block.sum()) + rho2 * float((per_block ** 2).sum())
    sa = active_violation(central, k0, u_past, plan)
    return cost + float(st.active_penalty) * float(sa.sum()) + rho2 * float((sa ** 2).sum())


def active_violation(qp: ZoneQP, k0: int, u_past: np.ndarray, plan: np.ndarray) -> np.ndarray:
    """Per slack block and active (SETPOINT) booster of ``qp``, the largest violation of
    ``u_b >= predicted inflow_b + margin`` by a plan (H, B) on the QP's active-row steps, as
    the zone QP prices it."""
    if not getattr(qp, "Na", 0):
        return np.zeros((qp.ns, 0))
    H, Bz = qp.H, qp.Bz
    ib = qp.inf
    gi, known_i = ib.assemble(k0, u_past, plan)
    Gi = sp.csr_matrix((gi, (ib.pattern_rows, ib.pattern_cols)), shape=(H * qp.Na, qp.nb * Bz))
    fidx = np.clip(np.arange(k0 + 1, k0 + H + 1), 0, qp.model.n_steps - 1)
    ifree = (qp.model.inflow_free[fidx][:, qp.act_global].reshape(-1)
             if qp.model.inflow_free is not None else 0.0)
    inflow = (Gi @ blocks_of(plan[:, qp.bz], qp) + ifree + known_i).reshape(H, qp.Na)
    ua = plan[:, qp.act_global]
    viol = np.maximum(inflow + qp.s.active_margin - ua, 0.0)
    tv = np.arange(k0 + 1, k0 + H + 1) <= qp.model.n_steps - 1
    viol[~tv] = 0.0
    ta = qp.tact
    per_block = np.zeros((qp.ns, qp.Na))
    np.maximum.at(per_block, qp.sblk[ta], viol[ta])
    return per_block


# --------------------------------------------------------------------------- cooperation

@dataclass
class CoopAgent:
    """One iterating agent at one step: ``solve(plan) -> ZoneSolution`` for a plan of all
    boosters (others fixed), its model booster columns, and the agents it is coupled with."""

    name: str
    cols: np.ndarray
    solve: object
    coupled: bool = True
    level: int = 0          # Gauss-Seidel sweep order (upstream first), Jacobi within a level
    deps: np.ndarray | None = None   # other boosters' columns its QP reads (None: all of them)


def plan_deps(qp: ZoneQP) -> np.ndarray:
    """Model booster columns, other than the zone's own, whose planned trajectories enter the
    zone QP's prediction (impulse-response terms of its nodes' outputs and SETPOINT inflows)."""
    cols = [qp.out.b[qp.out.bl < 0]]
    if getattr(qp, "inf", None) is not None:
        cols.append(qp.inf.b[qp.inf.bl < 0])
    return np.unique(np.concatenate(cols)).astype(np.int64)


@dataclass
class CoopResult:
    plan: np.ndarray
    iterations: int
    converged: bool
    deltas: list
    solutions: dict


_POOL: dict = {}


def agent_pool(workers: int | None = None) -> ThreadPoolExecutor | None:
    """A shared thread pool for the agents' solves of one Jacobi iteration (independent: each
    sees the same previous iterate; OSQP 1.1 holds the GIL, so on the benchmark this
    measured no faster than one after the other, and no slower), or None on one
    CPU / ``workers <= 1`` (or ``DWQC_COOP_THREADS=1``)."""
    if workers is None:
        workers = int(os.environ.get("DWQC_COOP_THREADS", "0")) or min(4, os.cpu_count() or 1)
    if workers <= 1:
        return None
    if workers not in _POOL:
        _POOL[workers] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="dwqc-coop")
    return _POOL[workers]


def solve_concurrently(calls: list, pool: ThreadPoolExecutor | None, *frozen: np.ndarray) -> list:
    """Results of the zero-argument ``calls`` (agents' solves), on ``pool`` when there is one
    and more than one call, else one after the other; the ``frozen`` arrays they all read are
    made read-only meanwhile (a solve that wrote to them would break the others' answers).
    The first failing call's error is raised, after all finished."""
    if pool is None or len(calls) <= 1:
        return [c() for c in calls]
    flags = [a.flags.writeable for a in frozen]
    for a in frozen:
        a.flags.writeable = False
    try:
        futs = [pool.submit(c) for c in calls]
        wait(futs)
    finally:
        for a, w in zip(frozen, flags):
            a.flags.writeable = w
    return [f.result() for f in futs]


def flow_levels(names: list[str], upstream: dict) -> dict[str, int]:
    """Sweep level of each agent: 0 for agents no other listed agent feeds, else one more
    than the highest level among the listed agents upstream of it (``upstream[a]``: agents
    whose boosters' chlorine reaches a's SETPOINT boosters' inflow). A cycle (possible when
    flows reverse over the horizon) is cut where the level would exceed the agent count."""
    lv = {a: 0 for a in names}
    present = set(names)
    for _ in range(len(names)):
        changed = False
        for a in names:
            ups = [u for u in upstream.get(a, ()) if u in present and u != a]
            want = min(len(names) - 1, 1 + max((lv[u] for u in ups), default=-1))
            if want > lv[a]:
                lv[a] = want
                changed = True
        if not changed:
            break
    return lv


def decentralize(agents: list[CoopAgent], plan0: np.ndarray, hold: np.ndarray,
                 pool: ThreadPoolExecutor | None = None) -> CoopResult:
    """No exchange (the decentralised baseline of the same agents): one pass in which every
    agent solves with the others' boosters at ``hold`` (H, B; their last applied values) and
    its own at ``plan0``; the plans are then put together as they are."""
    plan = plan0.copy()
    views = []
    for a in agents:
        v = hold.copy()
        v[:, a.cols] = plan0[:, a.cols]
        views.append(v)
    got = solve_concurrently([lambda a=a, v=v: a.solve(v, 1) for a, v in zip(agents, views)],
                             pool, *views)
    sols = {}
    for a, sol in zip(agents, got):
        sols[a.name] = sol
        plan[:, a.cols] = sol.U
    return CoopResult(plan, 1 if agents else 0, True, [], sols)


def cooperate(agents: list[CoopAgent], plan0: np.ndarray, tolerance: float, max_iterations: int,
              relaxation: float, pool: ThreadPoolExecutor | None = None) -> CoopResult:
    """Cooperative iterations from ``plan0`` (H, B); see the module docstring. Each iteration
    sweeps the agents' ``level``s in increasing order (upstream first): agents of one level
    solve against the same iterate (Jacobi; concurrently with a ``pool``, same answers: each
    solve only reads the iterate), and the next level sees their new trajectories
    (Gauss-Seidel). With chlorine flowing downstream, an upstream agent's QP does not depend
    on its downstream neighbours' plans, so one sweep already gives the downstream agents the
    upstream plan they will be held to (e.g. a SETPOINT booster's inflow). The convex
    combination (``relaxation``) applies to agents coupled to another agent of the same level
    (sharing a node); the first failing agent's error is raised, after all finished."""
    plan = plan0.copy()
    deltas: list[float] = []
    sols: dict = {}
    if not agents:
        return CoopResult(plan, 0, True, deltas, sols)
    order = sorted({a.level for a in agents})
    by_level = [[a for a in agents if a.level == lv] for lv in order]
    seen: dict = {}
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        delta = 0.0
        for group in by_level:
            for a in group:
                if a.deps is not None:
                    seen[a.name] = plan[:, a.deps].copy()
            new = plan.copy()
            got = solve_concurrently([lambda a=a: a.solve(plan, it) for a in group], pool, plan)
            for a, sol in zip(group, got):
                sols[a.name] = sol
                d = float(np.max(np.abs(sol.U - plan[:, a.cols]), initial=0.0))
                delta = max(delta, d)
                alpha = relaxation if a.coupled else 1.0
                new[:, a.cols] = (1.0 - alpha) * plan[:, a.cols] + alpha * sol.U
            plan = new
        deltas.append(delta)
        if delta <= tolerance:
            converged = True
            break
        # every agent already saw the final trajectories its QP reads (upstream levels were
        # solved before it in this sweep, nothing it depends on moved after): another sweep
        # would solve the same QPs again, so the sweep is the fixed point
        if all(not a.coupled and a.deps is not None
               and float(np.max(np.abs(plan[:, a.deps] - seen[a.name]), initial=0.0)) <= tolerance
               for a in agents):
            converged = True
            break
    return CoopResult(plan, it, converged, deltas, sols)


# --------------------------------------------------------------------------- soft switching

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
    boosters (same horizon and move blocking); their node sets may differ."""

    def __init__(self, old: ZoneQP | None, new: ZoneQP | None, omega: float):
        ref = new if new is not None else old
        if ref is None:
            raise ValueError("a blend needs at least one controller")
        self.old, self.new, self.w = old, new, float(omega)
        self.ref = ref
        if old is not None and new is not None and (old.H != new.H or old.nb != new.nb
                                                     or list(old.bz) != list(new.bz)
                                                     or not np.array_equal(old.bstart, new.bstart)):
            raise ValueError("blended controllers must share boosters, horizon and move blocking")
        self.H, self.nb, self.Bz, self.m = ref.H, ref.nb, ref.Bz, ref.m
        self.bstart = ref.bstart
        self.bz = ref.bz
        names_o = list(old.zone.nodes) if old is not None else []
        names_n = list(new.zone.nodes) if new is not None else []
        self.nodes = list(dict.fromkeys(names_o + names_n))
        self.io = {n: i for i, n in enumerate(names_o)}
        self.in_ = {n: i for i, n in enumerate(names_n)}

    def solve(self, k0: int, u_past: np.ndarray, bias_old: np.ndarray | None,
              bias_new: np.ndarray | None, u_others: np.ndarray,
              first_box: tuple[np.ndarray, np.ndarray] | None = None) -> ZoneSolution:
        """``first_box`` (lo, hi) (Bz,): bounds of the first move block of each booster (the
        monotone ramp of :func:`ramp_box`), intersected with the input bounds."""
        w, H, nb, Bz = self.w, self.H, self.nb, self.Bz
        nv = nb * Bz
        st = self.ref.s
        lam = float(st.du_weight)
        rho, rho2 = float(st.slack_penalty), float(st.slack_quadratic)
        parts = []
        for qp, bias, c in ((self.old, bias_old, 1.0 - w), (self.new, bias_new, w)):
            if qp is None:
                parts.append(None)
                continue
            GT, f, tvalid = qp.prediction_terms(k0, u_past, bias, u_others)
            GT = sp.csr_matrix(GT)
            infl = np.asarray(abs(GT).sum(axis=1)).reshape(-1) > 0
            parts.append((qp, GT, f, np.repeat(tvalid, qp.Nz) & infl, c))
        # objective in v: sum_c c * (GT v + f - r)' W (GT v + f - r) + lam |D v - e u_prev|^2
        P = sp.csr_matrix((nv, nv))
        q = np.zeros(nv)
        for p in parts:
            if p is None or p[4] <= 0:
                continue
            qp, GT, f, _, c = p
            W = sp.diags(np.tile(qp.w, H))
            r = np.tile(qp.ref, H)
            P = P + 2.0 * c * (GT.T @ W @ GT)
            q += 2.0 * c * (GT.T @ (W @ (f - r)))
        D = (sp.identity(nv) - (sp.diags(np.ones(nv - Bz), -Bz, shape=(nv, nv))
                                if nb > 1 else sp.csr_matrix((nv, nv)))).tocsr()
        u_prev = u_past[-1, self.bz]
        e0 = np.zeros(nv)
        e0[:Bz] = u_prev
        P = P + 2.0 * lam * (D.T @ D) + 1e-8 * sp.identity(nv)
        q += -2.0 * lam * (D.T @ e0)
        # band rows on the union of nodes, on the zone QPs' band steps (every step over the
        # head, sparser after: ZoneQP.tband), each Y_row = sum_s a_s (GT_s v + f_s)
        on_grid = np.zeros(H, dtype=bool)
        on_grid[self.ref.tband] = True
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
            if weight <= 1e-12:
                continue
            M = None
            cvec = np.zeros(H)
            valid = np.zeros(H, dtype=bool)
            lo_t = hi_t = None
            for p, idx, a in ((po, self.io, a_o), (pn, self.in_, a_n)):
                if p is None or a == 0.0:
                    continue
                qp, GT, f, vrow, _ = p
                j = idx[node]
                sel = np.arange(H) * qp.Nz + j
                Mi = a * GT[sel]
                M = Mi if M is None else M + Mi
                cvec += a * f[sel]
                valid |= vrow[sel]
                lo_t, hi_t = qp.lo_t[j], qp.hi_t[j]
            valid &= on_grid
            rows_M.append(M[valid])
            rows_c.append(cvec[valid])
            lo_rows.append(np.full(valid.sum(), lo_t))
            hi_rows.append(np.full(valid.sum(), hi_t))
            pen.append(np.full(valid.sum(), weight))
        if rows_M:
            M = sp.vstack(rows_M, format="csr")
            cv = np.concatenate(rows_c)
            lo_r, hi_r, wr = np.concatenate(lo_rows), np.concatenate(hi_rows), np.concatenate(pen)
        else:
            M, cv = sp.csr_matrix((0, nv)), np.zeros(0)
            lo_r = hi_r = wr = np.zeros(0)
        # SETPOINT active-booster rows u_b >= inflow_b + margin (soft): blended like the band
        # rows, (1 - w) rows_old + w rows_new, when both controllers have them (eq. 5.15)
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
            act_parts.append((tuple(qp.act_local), (E - Gi).tocsr(), ifree + known_i, tv, c))
        if len(act_parts) == 2 and act_parts[0][0] != act_parts[1][0]:
            act_parts = [max(act_parts, key=lambda p: p[4])]
        if act_parts:
            tot = sum(p[4] for p in act_parts)
            Ma = sum((p[4] / tot) * p[1] for p in act_parts)
            fa = sum((p[4] / tot) * p[2] for p in act_parts)
            tv = act_parts[0][3]
            for p in act_parts[1:]:
                tv = tv & p[3]
            Ma, la = Ma[tv], fa[tv] + st.active_margin
            M = sp.vstack([M, Ma], format="csr") if M.shape[0] else Ma
            cv = np.concatenate([cv, np.zeros(Ma.shape[0])])
            lo_r = np.concatenate([lo_r, la])
            hi_r = np.concatenate([hi_r, np.full(Ma.shape[0], np.inf)])
            wr = np.concatenate([wr, np.ones(Ma.shape[0])])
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
        u = np.concatenate([np.full(nr, inf), hi_r - cv, umax, np.full(nr, inf)])
        prob = QPProblem.build(Pfull, qfull, A, l, u, name="blend", **(st.solver or {}))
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
        slack = np.zeros((H, max(len(self.nodes), 1)))
        if nr:
            slack[0, 0] = float(s.max())
        return ZoneSolution(u_now=U[0].copy(), U=U, Y=np.zeros((H, len(self.nodes))),
                            slack=slack, active_slack=np.zeros((H, 0)), qp=sol)
