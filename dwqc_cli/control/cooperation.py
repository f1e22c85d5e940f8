"""Cooperation of the distributed agents (thesis 4.3.2, eq. 4.27).

* :func:`cooperate` — cooperative iterations of the agents. Each agent's QP covers every
  monitored node its boosters influence (its part of the global objective: the other nodes do
  not depend on its inputs), with the other agents' latest trajectories fixed. Agents are
  swept by flow level (:func:`flow_levels`: upstream agents, whose chlorine reaches a
  downstream SETPOINT booster's inflow, first — Gauss-Seidel across levels, Jacobi within a
  level); the new iterate of agent i is the convex combination ``(1 - a_i) U_i^c + a_i U_i*``
  (``a_i`` the relaxation when i shares a node with another agent of its level, else 1),
  until ``max |U_i* - U_i^c| <= tolerance`` for every agent or the iteration cap. Every
  iterate stays within the input bounds (convex combination of points of a box).
* :func:`decentralize` — the same agents without exchange (the decentralised baseline).
* :func:`global_cost` — the centralised zone QP's own objective (tracking + moves + input
  reference + exact and quadratic slack penalties) at any plan of all boosters; used to
  compare the distributed answer with the centralised one at the same step.
* :func:`reach_of`, :func:`inflow_reach` — which nodes and which SETPOINT boosters' inflow a
  group of boosters reaches in a model (an agent's share of the objective, the sweep order).

Plans are (H, B) arrays: mg/L per horizon step and model booster.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from dwqc_cli.control.zoneqp import ZoneQP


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
    horizon (r: the reference, the feedforward plan's where there is one) + lam sum over blocks
    (v_blk - v_blk-1)^2 + u_weight sum (v - u_nominal or the plan's block mean)^2 +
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
    ref, unom = central.plan_at(k0)          # the feedforward plan's, or the constants
    e = Y - (central.ref[None, :] if ref is None else ref)
    dv = np.diff(np.vstack([u_prev[None, :], v]), axis=0)
    cost = float((central.w[None, :] * e ** 2).sum() + float(st.du_weight) * (dv ** 2).sum())
    if st.u_weight:
        un = central._u_nom[None, :] if unom is None else unom
        cost += float(st.u_weight) * float(((v - un) ** 2).sum())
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
    sees the same previous iterate), or None (one after the other) unless ``workers`` or
    ``DWQC_COOP_THREADS`` asks for more than one thread. OSQP 1.1 holds the GIL, so threads
    only add hand-over cost: pipe17_break's 48 h loop took 5.35 s with 2 threads and 5.03 s
    without (2 cores), hence no pool by default."""
    if workers is None:
        workers = int(os.environ.get("DWQC_COOP_THREADS", "1") or 1)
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


# --------------------------------------------------------------------------- reach

COOP_REACH = 0.01   # mean summed gain (mg/L per mg/L) above which a booster reaches a node


def reach_of(model, boosters: tuple, threshold: float = COOP_REACH) -> set:
    """Nodes of ``model`` on which the boosters' identified gain (sum of impulse-response terms,
    averaged over the model's steps) is at least ``threshold``."""
    t = model.terms
    bi = [model.boosters.index(b) for b in boosters if b in model.boosters]
    if not len(t) or not bi:
        return set()
    sel = np.isin(t.b, bi)
    g = np.bincount(t.row[sel], weights=np.abs(t.nominal[sel]), minlength=model.n_outputs)
    g = g / max(1, model.n_steps)
    return {model.nodes[i] for i in np.nonzero(g >= threshold)[0]}


def inflow_reach(model, boosters: tuple, threshold: float = COOP_REACH) -> list:
    """SETPOINT boosters whose identified inflow the given boosters change by at least
    ``threshold`` (mean summed gain)."""
    t = model.inflow_terms
    bi = [model.boosters.index(b) for b in boosters if b in model.boosters]
    if t is None or not len(t) or not bi:
        return []
    sel = np.isin(t.b, bi)
    g = np.bincount(t.row[sel], weights=np.abs(t.nominal[sel]), minlength=len(model.boosters))
    g = g / max(1, model.n_steps)
    return [model.boosters[i] for i in np.nonzero(g >= threshold)[0]]


# --------------------------------------------------------------------------- prices

PRICE_STEP = 0.3    # damped price update (dual ascent step): the price jumps at the kink


class ActivePrices:
    """``cooperation.prices``: the multipliers of the downstream SETPOINT active rows (the rise
    of the downstream QPs' optimal cost per mg/L of inflow), per model booster and horizon
    step, damped by :data:`PRICE_STEP`; an upstream agent pays them per mg/L of inflow its
    moves cause, so that at a fixed point the agents' optimality conditions are the
    centralised QP's."""

    def __init__(self, H: int):
        self._p: dict[int, np.ndarray] = {}
        self._zero = np.zeros(H)

    def shift(self, keep: set) -> None:
        """Last step's prices shifted one step; only the boosters in ``keep`` (agents running
        their steady QP) keep publishing."""
        self._p = {j: np.concatenate([p[1:], p[-1:]]) for j, p in self._p.items() if j in keep}

    def linear_term(self, terms, down, k0: int, u_past: np.ndarray, plan: np.ndarray,
                    nv: int) -> np.ndarray | None:
        """The linear cost (nv,) on an agent's moves of the prices of the downstream boosters
        ``down`` whose inflow its moves change (``terms``: their inflow on its moves); None
        when every price is zero."""
        price = np.stack([self._p.get(int(j), self._zero) for j in down], axis=1)
        if not np.any(price):
            return None
        g, _ = terms.assemble(k0, u_past, plan)
        return np.bincount(terms.pattern_cols, weights=g * price.reshape(-1)[terms.pattern_rows],
                           minlength=nv)

    def publish(self, qp: ZoneQP, sol) -> None:
        """The prices of ``qp``'s active rows after a solve: -y of the rows (OSQP: y < 0 on an
        active lower bound), per horizon step, damped."""
        y = sol.qp.y[qp.r_act:qp.r_sa].reshape(qp.tact.size, qp.Na)
        for ia, j in enumerate(qp.act_global):
            pr = np.zeros(qp.H)
            pr[qp.tact] = np.maximum(-y[:, ia], 0.0)
            old = self._p.get(int(j))
            self._p[int(j)] = pr if old is None else (1 - PRICE_STEP) * old + PRICE_STEP * pr


# --------------------------------------------------------------------------- diagnostics

def compare_centralized(central: ZoneQP, central_tol: ZoneQP | None, k0: int,
                        u_past: np.ndarray, bias: np.ndarray, plan0: np.ndarray,
                        plan: np.ndarray, slack_penalty: float) -> dict:
    """The centralised QP of the same step (``central`` solved to 1e-6, ``central_tol`` at the
    agents' tolerance: the yardstick's noise floor) from ``plan0``, and the centralised
    objective (:func:`global_cost`) of the agents' ``plan`` and of each centralised plan."""
    sol = central.solve(k0, u_past, bias=bias, u_others=plan0)
    pc = plan0.copy()
    pc[:, central.bz] = sol.U
    out = {"cost_centralized": global_cost(central, k0, u_past, bias, pc, slack_penalty),
           "cost": global_cost(central, k0, u_past, bias, plan, slack_penalty),
           "centralized_ms": sol.qp.solve_ms}
    if central_tol is not None:
        st_sol = central_tol.solve(k0, u_past, bias=bias, u_others=plan0)
        pt = plan0.copy()
        pt[:, central_tol.bz] = st_sol.U
        out["cost_centralized_at_tolerance"] = global_cost(central, k0, u_past, bias, pt,
                                                           slack_penalty)
    return out


def cooperation_summary(rows: list[dict]) -> dict:
    """Sweeps per step and, when compared (:func:`compare_centralized`), the ratio of each
    plan's centralised objective to the centralised optimum (median, p95, share within 1 %)."""
    it = np.array([r["iterations"] for r in rows]) if rows else np.zeros(0)
    out = {"cooperation_iterations_median": float(np.median(it)) if it.size else None,
           "cooperation_iterations_max": int(it.max()) if it.size else None,
           "cooperation_converged_share": (float(np.mean([r["converged"] for r in rows]))
                                           if rows else None)}
    for name, num in (("cost_ratio_vs_centralized", "cost"),
                      ("centralized_at_tolerance_vs_centralized", "cost_centralized_at_tolerance")):
        ratio = np.array([r[num] / r["cost_centralized"] for r in rows
                          if np.isfinite(r.get(num, np.nan)) and r.get("cost_centralized", 0) > 0])
        if ratio.size:
            out[name] = {"median": float(np.median(ratio)), "p95": float(np.percentile(ratio, 95)),
                         "share_within_1pct": float(np.mean(ratio <= 1.01))}
    return out
