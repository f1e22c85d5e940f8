"""Distributed softly switched robustly feasible MPC (DSSRFMPC; thesis 2.3.3, 4.3.2, ch. 5, 6.4).

``controller: {type: rfmpc, mode: distributed}``. Before the run, for every operational state
the scenario implies (``normal``, each plant fault, overlapping faults) the controllers are made
ready: the state's model (``api.models_for``), its partition (zones, controls, zone states)
and, per agent, a zone QP on that model. Agents are fixed over the run — one per booster
(``agents: zone``) or one per region, the connected groups of boosters sharing controlled nodes
in *any* state (``agents: region``) — while their nodes, models and operational state change
with the plant's state.

Each control step:

1. bias feedback per state model (y_meas - one-step prediction, as in ``rfmpc``);
2. the fault management unit (oracle or residual detector) and the supervisory unit
   (:class:`~dwqc_cli.control.supervisor.Supervisor`) give every agent its state and switching
   phase;
3. per agent: ``hold`` — the last agreed trajectory (shifted) is applied and exchanged;
   ``blend`` — the blended QP of the old and new controllers with weight omega
   (:class:`~dwqc_cli.control.distributed.BlendQP`, eqs. 5.14-5.15); ``steady`` — the current
   state's zone QP; emergency — the emergency strategy (``off``: no injection, ``hold``: last
   value, ``constant``: ``emergency.value``), blended by omega with the old controller's plan
   while switching softly; idle agents (no node to control) hold their boosters;
4. adaptive cooperation: an agent whose controller changed since the last step starts the
   exchange with its predicted trajectory under its new controller (one solve given the
   others' agreed trajectories) instead of its last agreed one; then cooperative sweeps
   (:func:`~dwqc_cli.control.distributed.cooperate`), upstream agents first (those whose
   chlorine reaches a downstream SETPOINT booster's inflow), until the tolerance or the
   iteration cap. With ``cooperation.prices`` the upstream agents also pay the downstream
   active rows' current multipliers (damped by ``PRICE_STEP``) per mg/L of inflow they cause,
   so that a fixed point satisfies the centralised QP's optimality conditions. With
   ``cooperation.coupled_inputs`` (Stewart et al. 2010, coupled input constraints) such an
   upstream agent instead also plans the downstream SETPOINT boosters it feeds, over their
   nodes and active rows, and applies only its own boosters: its QP then sees what its inflow
   costs downstream, the downstream agents' best responses agree with its plan, and one
   sweep reaches the centralised optimum (its QP grows by its downstream neighbours');
5. optional diagnostic (``cooperation.compare_centralized``): the centralised QP of the same
   step, solved to 1e-6, and the ratio of the two plans' centralised objectives
   (:func:`~dwqc_cli.control.distributed.global_cost`).

Outputs: ``states.parquet`` (time_s, zone, state, controller, omega, iterations, phase,
previous, faults), ``cooperation.parquet`` (per step), and in ``kpis.json`` the
``switching_events``, ``operational_state_events`` and ``unserved_nodes`` (nodes of emergency
zones that no booster can serve, with their time and measured out-of-band time).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dwqc_cli.config.models import RFMPCController, Scenario
from dwqc_cli.control.base import _BUILDERS, initial_values, register
from dwqc_cli.control.distributed import (BlendQP, CoopAgent, agent_pool, cooperate, decentralize,
                                          flow_levels, global_cost, plan_deps, ramp_box,
                                          ramp_steps)
from dwqc_cli.control.rfmpc import SLACK_TOL, booster_groups, resolve_models, zone_settings
from dwqc_cli.control.supervisor import OracleDetector, ResidualDetector, Supervisor
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSolution, _TermBlock
from dwqc_cli.errors import ScenarioError, SolverError

PRICE_STEP = 0.3    # damped price update (dual ascent step): the price jumps at the kink
_RANK = {"normal": 0, "disturbed": 1, "emergency": 2}


# --------------------------------------------------------------------------- state structure

@dataclass
class StateInfo:
    """What the partition stage says about one operational state."""

    name: str
    faults: frozenset
    controls: dict            # booster -> controlled nodes
    influence: dict           # booster -> nodes it has an impact on
    zone_state: dict          # booster -> normal | disturbed | emergency
    uncontrolled: list = field(default_factory=list)


def states_from_partition(res) -> list[StateInfo]:
    out = []
    for sp_ in res.states:
        if sp_.error:
            continue
        out.append(StateInfo(name=sp_.name, faults=frozenset(sp_.active_faults),
                             controls={b: list(v) for b, v in sp_.controls.items()},
                             influence={b: list(v) for b, v in sp_.impact.items()},
                             zone_state=dict(sp_.zone_state), uncontrolled=list(sp_.uncontrolled)))
    return out


def agent_groups(infos: list[StateInfo], boosters: list[str], how: str) -> list[tuple[str, ...]]:
    """Agents fixed over the run: per booster that controls something in some state ('zone'),
    or connected groups of boosters sharing a controlled node in some state ('region')."""
    live = [b for b in boosters if any(s.controls.get(b) for s in infos)]
    if how == "zone":
        return [(b,) for b in live]
    return booster_groups([s.controls for s in infos], live)


@dataclass
class StateSet:
    """The controllers ready for one operational state."""

    info: StateInfo
    model: Any
    qps: dict                 # agent -> ZoneQP | None (idle or emergency)
    agent_state: dict         # agent -> normal | disturbed | emergency
    own_nodes: dict           # agent -> nodes it controls
    unserved: dict            # agent -> nodes of its normal zone nobody controls now
    term_block: Any = None
    central: ZoneQP | None = None       # centralised comparator, solved to 1e-6
    central_tol: ZoneQP | None = None   # the same at the agents' solver tolerance
    prices: dict = field(default_factory=dict)     # agent -> (_TermBlock of the downstream
    #                                                SETPOINT boosters' inflow on its moves, their model indices)
    upstream: dict = field(default_factory=dict)   # agent -> agents whose chlorine reaches its
    #                                                SETPOINT boosters' inflow (sweep order)
    coupled: dict = field(default_factory=dict)    # agent -> (ZoneQP over its boosters and the
    #                                                downstream ones it feeds, own local columns,
    #                                                the downstream agents)


def _agent_name(boosters: tuple[str, ...]) -> str:
    return "+".join(boosters)


# --------------------------------------------------------------------------- controller

@dataclass
class DSSRFMPC:
    scenario: Scenario
    settings: RFMPCController
    sets: dict                        # frozenset(faults) -> StateSet
    agents: list                      # agent names
    agent_boosters: dict              # agent -> boosters
    boosters: tuple                   # model booster order
    dt: float
    H: int
    u_init_model: np.ndarray
    to_scenario: np.ndarray
    monitored: list
    supervisor: Supervisor
    zone_factory: Any = None
    drives_boosters: bool = True
    ramp: bool = True                 # soft switching as a monotone ramp (distributed.ramp_box)
    price_active: bool = False        # upstream agents price downstream active rows (cooperation.prices)
    warnings: list = field(default_factory=list)

    def __post_init__(self) -> None:
        B = len(self.boosters)
        any_model = next(iter(self.sets.values())).model
        self.n_steps = any_model.n_steps
        self.u_hist = np.zeros((self.n_steps, B))
        self.bias = {k: np.zeros(s.model.n_outputs) for k, s in self.sets.items()}
        self.cols = {a: np.array([self.boosters.index(b) for b in self.agent_boosters[a]])
                     for a in self.agents}
        in_agent = np.zeros(B, dtype=bool)
        for a in self.agents:
            in_agent[self.cols[a]] = True
        self.fixed_cols = np.nonzero(~in_agent)[0]
        self.plan: np.ndarray | None = None
        self._labels: dict[str, str] = {}
        self._prices: dict[int, np.ndarray] = {}      # model booster -> active-row price (H,)
        self._zero_price = np.zeros(self.H)
        self._dep_cache: dict[int, np.ndarray] = {}
        self._emerg_hold: dict[str, np.ndarray] = {}
        self._monitor_idx = {n: i for i, n in enumerate(self.monitored)}
        c = self.settings.cooperation
        self.tolerance = max(c.tolerance, 10.0 * self.settings.solver_tolerance)
        self._stats_lock = threading.Lock()
        self.stats: dict = {"solve_ms": [], "iterations": [], "infeasible_steps": 0,
                            "mode": "distributed", "agents_by": self.settings.agents,
                            "agents": {a: list(self.agent_boosters[a]) for a in self.agents},
                            "states": {s.info.name: {"faults": sorted(k),
                                                     "agent_state": s.agent_state,
                                                     "nodes": s.own_nodes}
                                       for k, s in self.sets.items()},
                            "horizon_steps": self.H,
                            "move_blocking": self.settings.move_blocking,
                            "switching": {"mode": self.settings.switching.mode,
                                          "steps": self.settings.switching.steps,
                                          "hold_steps": self.settings.switching.hold_steps},
                            "fault_detection": self.settings.fault_detection.mode,
                            "emergency_strategy": self.settings.emergency.strategy,
                            "cooperation_tolerance_mg_L": self.tolerance,
                            "adaptive_presolves": 0, "blend_solves": 0}
        self.coop_rows: list[dict] = []
        self._unserved: dict[str, dict] = {}
        self._k_last = -1

    # -- helpers ---------------------------------------------------------------------------
    def _set(self, faults: frozenset) -> StateSet:
        if faults in self.sets:
            return self.sets[faults]
        # an unknown combination: the largest known state contained in it
        best = max((k for k in self.sets if k <= faults), key=len, default=frozenset())
        return self.sets[best]

    def _bias_update(self, k0: int, y: np.ndarray) -> None:
        g = self.settings.feedback_gain
        for key, st in self.sets.items():
            m = st.model
            if st.term_block is None:
                st.term_block = _TermBlock(m.terms, np.arange(m.n_outputs), np.zeros(0, dtype=np.int64),
                                           m.n_inputs, 1, np.zeros(1, dtype=np.int64), 1)
                st.mon_cols = np.array([m.nodes.index(n) if n in m.nodes else -1
                                        for n in self.monitored], dtype=np.int64)
            y_hat = m.free[min(k0, m.n_steps - 1)] + st.term_block.one_step(k0, self.u_hist[:k0])
            d_new = self.bias[key].copy()
            ok = (st.mon_cols >= 0) & np.isfinite(y)
            d_new[st.mon_cols[ok]] = y[ok] - y_hat[st.mon_cols[ok]]
            self.bias[key] = self.bias[key] + g * (d_new - self.bias[key])

    def _emergency_plan(self, a: str, last: np.ndarray) -> np.ndarray:
        e = self.settings.emergency
        cols = self.cols[a]
        bmap = {b.node: b for b in self.scenario.boosters}
        lo = np.array([bmap[b].u_min for b in self.agent_boosters[a]])
        hi = np.array([bmap[b].u_max for b in self.agent_boosters[a]])
        if e.strategy == "hold":
            val = self._emerg_hold.setdefault(a, last[cols].copy())
        elif e.strategy == "constant":
            val = np.clip(np.full(cols.size, e.value if e.value is not None else 0.0), lo, hi)
        else:
            val = lo.copy()
        return np.tile(val, (self.H, 1))

    def _deps(self, qp: ZoneQP) -> np.ndarray:
        d = self._dep_cache.get(id(qp))
        if d is None:
            d = self._dep_cache[id(qp)] = plan_deps(qp)
        return d

    def _qp_solver(self, qp: ZoneQP, key: frozenset, k0: int, u_past: np.ndarray, used: set,
                   priced: tuple | None = None):
        """An agent's solve(plan, it) on its zone QP. ``priced`` (term block, downstream booster
        indices): the inflow of downstream SETPOINT boosters depends on this agent's moves;
        their active rows' current prices (the downstream QPs' multipliers: the rise of their
        optimal cost per mg/L of inflow) enter this agent's cost as a linear term, so that at
        a fixed point the agents' optimality conditions are the centralised QP's."""
        def solve(plan: np.ndarray, it: int) -> ZoneSolution:
            if id(qp) in used and hasattr(qp, "_last_sol"):
                qp._last_sol = None      # same step: no second shift of the warm start
            used.add(id(qp))
            b = self.bias[key][qp.nz]
            data = None
            if priced is not None:
                tb, down = priced
                price = np.stack([self._prices.get(int(j), self._zero_price) for j in down], axis=1)
                if np.any(price):
                    g, _ = tb.assemble(k0, u_past, plan)
                    data = qp.step_data(k0, u_past, b, plan)
                    q = data["q"].copy()
                    q[:qp.nv] += np.bincount(tb.pattern_cols, weights=g * price.reshape(-1)[tb.pattern_rows],
                                             minlength=qp.nv)
                    data["q"] = q
            sol = qp.solve(k0, u_past, bias=b, u_others=plan, data=data)
            if qp.Na:
                # prices of this agent's active rows for its upstream neighbours: -y of the
                # rows (OSQP: y < 0 on an active lower bound), per horizon step
                y = sol.qp.y[qp.r_act:qp.r_sa].reshape(qp.tact.size, qp.Na)
                for ia, j in enumerate(qp.act_global):
                    pr = np.zeros(qp.H)
                    pr[qp.tact] = np.maximum(-y[:, ia], 0.0)
                    old = self._prices.get(int(j))
                    self._prices[int(j)] = pr if old is None else (1 - PRICE_STEP) * old + PRICE_STEP * pr
            self.stats["solve_ms"].append(sol.qp.solve_ms)
            self.stats["iterations"].append(sol.qp.iterations)
            return sol
        return solve

    def _upstream(self, status: dict) -> dict:
        """Sweep order: agent -> agents upstream of it (their chlorine reaches its SETPOINT
        boosters' inflow), by the current and (while switching) previous state's flows."""
        ups: dict = {}
        for a in self.agents:
            st = status[a]
            for key in {st.faults, getattr(st, "previous_faults", st.faults)}:
                for b, us in self._set(key).upstream.items():
                    ups.setdefault(b, set()).update(us)
        return ups

    def _new_state_preview(self, status: dict, ups: dict, k0: int, u_past: np.ndarray,
                           plan0: np.ndarray, used: set) -> np.ndarray:
        """Where the new controllers of the agents being switched softly will take their
        boosters: each blending agent's new-state QP solved alone, upstream first, given the
        previews of the others (they switch together: at the engage step each meets the
        others' new controllers, not their old plans) and the rest's agreed plans. The
        ramp of each blend step aims at its agent's preview at the engage step. Without
        exchange (``cooperation.exchange: false``) each sees the others at their last
        values instead."""
        exchange = self.settings.cooperation.exchange
        plan = plan0.copy()
        last = u_past[-1]
        hold = np.tile(last, (self.H, 1))
        todo = []
        for a in self.agents:
            st = status[a]
            if st.phase != "blend":
                continue
            cur = self._set(st.faults)
            qp = cur.qps.get(a)
            if cur.agent_state.get(a) == "emergency":      # it will apply the strategy
                plan[:, self.cols[a]] = self._emergency_plan(a, last)
            elif qp is None:                               # idle: it will hold
                plan[:, self.cols[a]] = last[self.cols[a]]
            else:
                todo.append((a, cur, qp))
        lv = flow_levels([a for a, _, _ in todo], ups)
        for a, cur, qp in sorted(todo, key=lambda t: lv[t[0]]):
            sol = qp.solve(k0, u_past, bias=self.bias[cur.info.faults][qp.nz],
                           u_others=plan if exchange else hold)
            used.add(id(qp))
            plan[:, self.cols[a]] = sol.U
        return plan

    # -- the step --------------------------------------------------------------------------
    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        t_step = time.perf_counter()
        k0 = int(round(time_s / self.dt))
        if k0 >= self.n_steps - 1:
            raise ScenarioError(f"the models cover {self.n_steps} control steps; the run asks "
                                f"for step {k0}", fix="identify with the scenario's duration + horizon")
        if k0 > 0:
            self.u_hist[k0 - 1][self.to_scenario] = np.asarray(measurements.injection, dtype=float)
        y = np.asarray(measurements.chlorine, dtype=float)
        self._bias_update(k0, y)
        self._k0 = k0
        status = self.supervisor.update(k0, time_s, measurements)
        u_past = self.u_hist[:k0] if k0 > 0 else self.u_init_model[None, :]
        last = u_past[-1].copy()
        H = self.H
        if self.plan is None:
            plan0 = np.tile(last, (H, 1))
        else:
            plan0 = np.vstack([self.plan[1:], self.plan[-1:]])
            plan0[:, self.fixed_cols] = last[self.fixed_cols]
        used: set = set()
        # last step's active-row prices, shifted one step, start this step's first sweep;
        # only agents that run their steady QP this step keep publishing them
        steady_cols = {int(j) for a in self.agents if status[a].phase not in ("hold", "blend")
                       for j in self.cols[a]}
        self._prices = {j: np.concatenate([p[1:], p[-1:]]) for j, p in self._prices.items()
                        if j in steady_cols}
        ups = self._upstream(status)
        preview = (self._new_state_preview(status, ups, k0, u_past, plan0, used)
                   if self.ramp and any(status[a].phase == "blend" for a in self.agents) else None)
        iterating: list[CoopAgent] = []
        labels: dict[str, str] = {}
        coupled_nodes: dict[str, set] = {}
        for a in self.agents:
            st = status[a]
            cur = self._set(st.faults)
            prev = self._set(getattr(st, "previous_faults", st.faults))
            cols = self.cols[a]
            cur_em = cur.agent_state.get(a) == "emergency"
            if st.phase == "hold":
                labels[a] = "hold"
                continue                                  # plan0 rows = last agreed, shifted
            if st.phase == "blend":
                w = st.omega
                old_qp, new_qp = prev.qps.get(a), cur.qps.get(a)
                old_em = prev.agent_state.get(a) == "emergency"
                labels[a] = f"blend {prev.info.name}->{cur.info.name}"
                if cur_em or old_em:
                    e_plan = self._emergency_plan(a, last)
                    side = old_qp if cur_em else new_qp
                    side_key = prev.info.faults if cur_em else cur.info.faults
                    if side is None:
                        plan0[:, cols] = e_plan
                        continue
                    base = self._qp_solver(side, side_key, k0, u_past, used)
                    wq = (1.0 - w) if cur_em else w

                    def solve(plan, it, base=base, e_plan=e_plan, wq=wq):
                        s = base(plan, it)
                        U = wq * s.U + (1.0 - wq) * e_plan
                        return ZoneSolution(U[0].copy(), U, s.Y, s.slack, s.active_slack, s.qp)
                    iterating.append(CoopAgent(a, cols, solve))
                    coupled_nodes[a] = set(side.zone.nodes)
                    continue
                if old_qp is None and new_qp is None:
                    plan0[:, cols] = last[cols]
                    continue
                blend = BlendQP(old_qp, new_qp, w)
                kb_o, kb_n = prev.info.faults, cur.info.faults
                box = None
                if self.ramp:
                    # monotone ramp towards where the new controller plans to be when it takes
                    # over (solved alone at this step given the others' agreed plans: its plan
                    # at the engage step, so that the ramp also absorbs the move it would make
                    # then; an idle one holds)
                    if new_qp is not None:
                        steps_left = ramp_steps(w, self.settings.switching.steps)
                        u_new = preview[min(steps_left - 1, self.H - 1), cols]
                        self.stats["ramp_solves"] = self.stats.get("ramp_solves", 0) + 1
                    else:
                        u_new = last[cols]
                    box = ramp_box(last[cols], u_new, w, self.settings.switching.steps)

                def solve(plan, it, blend=blend, old_qp=old_qp, new_qp=new_qp, kb_o=kb_o, kb_n=kb_n,
                          box=box):
                    s = blend.solve(k0, u_past,
                                    self.bias[kb_o][old_qp.nz] if old_qp is not None else None,
                                    self.bias[kb_n][new_qp.nz] if new_qp is not None else None, plan,
                                    first_box=box)
                    with self._stats_lock:
                        self.stats["blend_solves"] += 1
                    self.stats["solve_ms"].append(s.qp.solve_ms)
                    self.stats["iterations"].append(s.qp.iterations)
                    return s
                # the blend reads the others' plans through both controllers' terms; the ramp
                # box is fixed for the step
                deps = np.unique(np.concatenate([self._deps(q) for q in (old_qp, new_qp)
                                                 if q is not None]))
                iterating.append(CoopAgent(a, cols, solve, deps=deps))
                coupled_nodes[a] = set(blend.nodes)
                continue
            # steady
            if cur_em:
                labels[a] = f"emergency:{self.settings.emergency.strategy}"
                plan0[:, cols] = self._emergency_plan(a, last)
                continue
            self._emerg_hold.pop(a, None)
            qp = cur.qps.get(a)
            if qp is None:
                labels[a] = "idle"
                plan0[:, cols] = last[cols]
                continue
            labels[a] = cur.info.name
            aug = cur.coupled.get(a)
            # only while the downstream agents run their steady QPs too (a blending or held
            # one follows its ramp or last plan, not the controller the copy assumes)
            if aug is not None and all(status[o].phase not in ("hold", "blend") for o in aug[2]):
                # plans its downstream neighbours' boosters too, applies its own
                base = self._qp_solver(aug[0], cur.info.faults, k0, u_past, used)

                def solve(plan, it, base=base, own=aug[1]):
                    s = base(plan, it)
                    U = s.U[:, own]
                    return ZoneSolution(U[0].copy(), U, s.Y, s.slack, s.active_slack, s.qp)
                iterating.append(CoopAgent(a, cols, solve, deps=self._deps(aug[0])))
                coupled_nodes[a] = set(aug[0].zone.nodes)
                continue
            solver = self._qp_solver(qp, cur.info.faults, k0, u_past, used,
                                     priced=cur.prices.get(a) if self.price_active else None)
            # the QP reads the others' plans through its terms; with prices it also reads the
            # downstream prices, which change with the downstream plans: no shortcut then
            priced = self.price_active and cur.prices.get(a) is not None
            iterating.append(CoopAgent(a, cols, solver, deps=None if priced else self._deps(qp)))
            coupled_nodes[a] = set(qp.zone.nodes)
        levels = flow_levels([ag.name for ag in iterating], ups)
        for ag in iterating:
            ag.level = levels[ag.name]
        for ag in iterating:        # (all levels set first: the test reads the others')
            # averaged update only when sharing a node with an agent of the same level (Jacobi);
            # averaging the plans of priced agents as well was measured slower and no closer
            ag.coupled = any(
                coupled_nodes[ag.name] & coupled_nodes[o.name]
                for o in iterating if o.name != ag.name and o.level == ag.level)
        # adaptive cooperation: a changed controller starts from its predicted trajectory
        changed = [ag for ag in iterating if self._labels.get(ag.name) != labels.get(ag.name)]
        c = self.settings.cooperation
        if changed and self.plan is not None and c.exchange:
            for ag in changed:
                s = ag.solve(plan0, 0)
                plan0[:, ag.cols] = s.U
                self.stats["adaptive_presolves"] += 1
        if c.exchange:
            res = cooperate(iterating, plan0, self.tolerance, c.max_iterations, c.relaxation,
                            pool=agent_pool())
        else:
            res = decentralize(iterating, plan0, np.tile(last, (H, 1)), pool=agent_pool())
        plan = res.plan
        self.plan = plan
        self._labels = labels
        u_model = last.copy()
        for a in self.agents:
            u_model[self.cols[a]] = plan[0, self.cols[a]]
        # infeasibility: band slack of the last iterate
        bad = [n for ag in iterating for n in _bad_nodes(res.solutions.get(ag.name))]
        if bad:
            self.stats["infeasible_steps"] += 1
        row = {"time_s": float(time_s), "iterations": res.iterations, "converged": res.converged,
               "agents_iterating": len(iterating), "last_delta_mg_L": res.deltas[-1] if res.deltas else 0.0,
               "step_ms": 0.0, "cost": np.nan, "cost_centralized": np.nan,
               "cost_centralized_at_tolerance": np.nan}
        if c.compare_centralized:
            key = self.supervisor.known if self.supervisor.known in self.sets else \
                self._set(self.supervisor.known).info.faults
            self._compare(row, self.sets[key], k0, u_past, plan0, plan)
        row["step_ms"] = (time.perf_counter() - t_step) * 1e3
        self.coop_rows.append(row)
        self._track_unserved(k0, time_s, status, y)
        for a in self.agents:
            st = status[a]
            cur = self._set(st.faults)
            self.supervisor_rows.append({
                "time_s": float(time_s), "zone": a, "state": cur.agent_state.get(a, "normal"),
                "controller": labels.get(a, "idle"), "omega": float(st.omega),
                "iterations": int(res.iterations), "phase": st.phase, "previous": st.previous,
                "faults": ",".join(sorted(st.faults))})
        self._k_last = k0
        return u_model[self.to_scenario]

    def _compare(self, row: dict, st: StateSet, k0: int, u_past: np.ndarray, plan0: np.ndarray,
                 plan: np.ndarray) -> None:
        if st.central is None:
            st.central = self.zone_factory(st, "central")
        cq = st.central
        if cq is None:
            return
        sol = cq.solve(k0, u_past, bias=self.bias[st.info.faults][cq.nz], u_others=plan0)
        pc = plan0.copy()
        pc[:, cq.bz] = sol.U
        rho = float(self.settings.slack_penalty)
        b = self.bias[st.info.faults][cq.nz]
        row["cost_centralized"] = global_cost(cq, k0, u_past, b, pc, rho)
        row["cost"] = global_cost(cq, k0, u_past, b, plan, rho)
        row["centralized_ms"] = sol.qp.solve_ms
        # the same centralised QP at the agents' own solver tolerance: the cost a centralised
        # controller would reach in the loop (the yardstick's noise floor)
        if st.central_tol is None:
            st.central_tol = self.zone_factory(st, "central_tol", accurate=False)
        ct = st.central_tol
        st_sol = ct.solve(k0, u_past, bias=b, u_others=plan0)
        pt = plan0.copy()
        pt[:, ct.bz] = st_sol.U
        row["cost_centralized_at_tolerance"] = global_cost(cq, k0, u_past, b, pt, rho)

    def _track_unserved(self, k0: int, t: float, status: dict, y: np.ndarray) -> None:
        for a in self.agents:
            cur = self._set(status[a].faults)
            for n in cur.unserved.get(a, []):
                rec = self._unserved.setdefault((a, n, cur.info.name), {
                    "zone": a, "node": n, "state": cur.info.name, "from_h": t / 3600.0,
                    "steps": 0, "out_of_band_steps": 0})
                rec["until_h"] = (t + self.dt) / 3600.0
                rec["steps"] += 1
                i = self._monitor_idx.get(n)
                if i is not None and np.isfinite(y[i]):
                    band = self.scenario.band_of(n)
                    if not band.low <= y[i] <= band.high:
                        rec["out_of_band_steps"] += 1

    @property
    def supervisor_rows(self) -> list:
        if not hasattr(self, "_rows"):
            self._rows = []
        return self._rows

    # -- outputs ---------------------------------------------------------------------------
    def summary(self) -> dict:
        it = np.array([r["iterations"] for r in self.coop_rows]) if self.coop_rows else np.zeros(0)
        out = {"cooperation_iterations_median": float(np.median(it)) if it.size else None,
               "cooperation_iterations_max": int(it.max()) if it.size else None,
               "cooperation_converged_share": (float(np.mean([r["converged"] for r in self.coop_rows]))
                                               if self.coop_rows else None)}
        ratio = [r["cost"] / r["cost_centralized"] for r in self.coop_rows
                 if np.isfinite(r.get("cost", np.nan)) and r.get("cost_centralized", 0) > 0]
        if ratio:
            ratio = np.array(ratio)
            out["cost_ratio_vs_centralized"] = {
                "median": float(np.median(ratio)), "p95": float(np.percentile(ratio, 95)),
                "share_within_1pct": float(np.mean(ratio <= 1.01))}
            tol = np.array([r["cost_centralized_at_tolerance"] / r["cost_centralized"]
                            for r in self.coop_rows if r.get("cost_centralized", 0) > 0
                            and np.isfinite(r.get("cost_centralized_at_tolerance", np.nan))])
            if tol.size:
                out["centralized_at_tolerance_vs_centralized"] = {
                    "median": float(np.median(tol)), "p95": float(np.percentile(tol, 95)),
                    "share_within_1pct": float(np.mean(tol <= 1.01))}
        return out

    def unserved(self) -> list[dict]:
        out = []
        for rec in self._unserved.values():
            r = dict(rec)
            r["duration_h"] = r["steps"] * self.dt / 3600.0
            r["out_of_band_h"] = r["out_of_band_steps"] * self.dt / 3600.0
            out.append(r)
        return out

    def artifacts(self, rd) -> None:
        import json

        import pandas as pd

        from dwqc_cli.results.tables import parquet_bytes
        self.stats.update(self.summary())
        if self.supervisor_rows:
            rd.write_bytes("states.parquet", parquet_bytes(pd.DataFrame(self.supervisor_rows),
                                                           {"units": {"time_s": "s"}}))
        if self.coop_rows:
            rd.write_bytes("cooperation.parquet", parquet_bytes(pd.DataFrame(self.coop_rows),
                                                                {"units": {"time_s": "s", "step_ms": "ms"}}))
        p = rd.path("kpis.json")
        if p.is_file():
            k = json.loads(p.read_text())
            k["switching_events"] = [e for e in self.supervisor.events if e.get("event") != "assessed"]
            k["operational_state_events"] = [e for e in self.supervisor.events if e.get("event") == "assessed"]
            k["unserved_nodes"] = self.unserved()
            k.setdefault("solver", {}).update(self.summary())
            rd.write_text("kpis.json", json.dumps(k, indent=2, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    raise TypeError(type(o))


def _bad_nodes(sol) -> list:
    if sol is None or not sol.slack.size:
        return []
    return list(np.nonzero(sol.slack.max(axis=0) > SLACK_TOL)[0])


# --------------------------------------------------------------------------- build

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


def build_dssrfmpc(scenario: Scenario, network, **context: Any) -> DSSRFMPC:
    """Context keys (all optional): ``models`` {state name: StateModel}, ``states``
    [StateInfo] (else the partition stage), ``predicted`` {frozenset(faults): HydraulicRecord}
    for the residual detector (else ``operational_states``), ``loaded``."""
    c: RFMPCController = scenario.controller
    models = resolve_models(scenario, network, context)
    infos = context.get("states")
    if infos is None:
        from dwqc_cli.partition.cache import cached_partition as partition
        infos = states_from_partition(partition(context.get("loaded") or scenario, network))
    infos = [s for s in infos if s.name in models]
    if not infos:
        raise ScenarioError("no operational state has both a model and a partition")
    normal = next((s for s in infos if not s.faults), infos[0])
    m0 = models[normal.name]
    dt = float(scenario.time.control_step)
    boosters = tuple(m0.boosters)
    for s in infos:
        if tuple(models[s.name].boosters) != boosters:
            raise ScenarioError(f"state {s.name}: model boosters differ from the normal state's")
    bids = scenario.booster_ids
    missing = [b for b in bids if b not in boosters]
    if missing:
        raise ScenarioError(f"booster(s) {', '.join(missing)} have no identified model",
                            field="boosters", fix="re-run dwqc identify")
    groups = agent_groups(infos, [b for b in bids], c.agents)
    mon = scenario.monitored_ids
    eps = {n: float(c.safety_zone) if not isinstance(c.safety_zone, str) else 0.03 for n in mon}

    coop_reach = float(context.get("coop_reach", COOP_REACH))

    def make_qp(st: StateSet, name: str, boosters_: tuple, nodes_: tuple,
                accurate: bool = False) -> ZoneQP:
        z = Zone(name, boosters_, nodes_)
        zs = zone_settings(scenario, c, st.model, z, eps)
        if accurate:
            # the centralised comparator is a yardstick: solved to 1e-6, far below the agents'
            # tolerance, so that cost ratios measure cooperation, not OSQP's stopping point
            zs = dataclasses.replace(zs, solver={**zs.solver, "eps_abs": 1e-6, "eps_rel": 1e-6,
                                                 "max_iter": 50000})
        return ZoneQP(st.model, z, zs, name=f"{st.info.name}:{name}")

    live_all = {b for g in groups for b in g}
    sets: dict = {}
    for s in infos:
        st = StateSet(info=s, model=models[s.name], qps={}, agent_state={}, own_nodes={}, unserved={})
        controlled = {n for v in s.controls.values() for n in v}
        downs: dict = {}      # agent -> {downstream SETPOINT booster it feeds: owning agent}
        for g in groups:
            a = _agent_name(g)
            state = max((s.zone_state.get(b, "normal") for b in g), key=_RANK.get, default="normal")
            st.agent_state[a] = state
            own = [n for n in mon if any(n in s.controls.get(b, []) for b in g)]
            # the global objective restricted to what the agent's inputs change: every
            # controlled node its boosters reach in this state's model (and the partition's
            # influence), so that cooperation converges to the centralised optimum
            near = ({n for b in g for n in s.influence.get(b, [])}
                    | reach_of(models[s.name], g, coop_reach)) & controlled
            nodes = tuple(n for n in mon if n in set(own) | near and n in st.model.nodes)
            st.own_nodes[a] = own
            normal_nodes = {n for b in g for n in normal.controls.get(b, [])}
            st.unserved[a] = [n for n in mon if n in normal_nodes and n not in controlled]
            st.qps[a] = (make_qp(st, a, g, nodes) if own and state != "emergency" else None)
            # cooperation sees the SETPOINT active rows its boosters' chlorine reaches (the
            # downstream boosters' inflow): those boosters are pinned at the agreed plan
            down = tuple(b for b in inflow_reach(st.model, g, coop_reach) if b not in g
                         and b in live_all)
            downs[a] = {b: next(_agent_name(h) for h in groups if b in h) for b in down}
            for owner in downs[a].values():
                st.upstream.setdefault(owner, set()).add(a)
            if st.qps[a] is not None and down:
                q = st.qps[a]
                di = np.array([st.model.boosters.index(b) for b in down], dtype=np.int64)
                st.prices[a] = (_TermBlock(st.model.inflow_terms, di, q.bz, st.model.n_inputs, q.H,
                                           q.blk, q.nb), di)
        if c.cooperation.coupled_inputs:
            # coupled input constraints (u_down >= inflow(u_up)): the upstream agent also plans
            # the downstream SETPOINT boosters it feeds, with their nodes and active rows (the
            # decision space augmented as in Stewart et al. 2010), so that its QP sees what its
            # inflow costs downstream; it applies only its own boosters
            for g in groups:
                a = _agent_name(g)
                q = st.qps.get(a)
                if q is None:
                    continue
                extra_b, extra_n, owners = [], [], []
                for b, owner in downs[a].items():
                    oq = st.qps.get(owner)
                    if oq is None:        # idle or emergency downstream: its plan is fixed
                        continue
                    extra_b.append(b)
                    extra_n.extend(oq.zone.nodes)
                    owners.append(owner)
                if not extra_b:
                    continue
                bz = tuple(g) + tuple(b for b in dict.fromkeys(extra_b))
                nodes = tuple(n for n in mon if n in set(q.zone.nodes) | set(extra_n))
                st.coupled[a] = (make_qp(st, a, bz, nodes), np.arange(len(g)),
                                 tuple(dict.fromkeys(owners)))
        sets[s.faults] = st

    def zone_factory(st: StateSet, name: str, accurate: bool = True) -> ZoneQP | None:
        live = tuple(b for g in groups for b in g)
        nodes = tuple(n for n in mon if any(n in st.info.controls.get(b, []) for b in live))
        return make_qp(st, name, live, nodes, accurate=accurate) if nodes else None

    # fault management and supervision
    fd = c.fault_detection
    if fd.mode == "residual":
        predicted = context.get("predicted")
        if predicted is None:
            from dwqc_cli.hydraulics import operational_states
            predicted = {frozenset(o.active_faults): o.record
                         for o in operational_states(context.get("loaded") or scenario, network)
                         if o.ok}
        detector = ResidualDetector(predicted, threshold=fd.threshold)
    else:
        detector = OracleDetector(scenario.faults, dt, fd.delay_steps)
    agents = [_agent_name(g) for g in groups]

    def zone_states(faults: frozenset) -> dict:
        st = sets.get(faults)
        if st is None:
            best = max((k for k in sets if k <= faults), key=len, default=frozenset())
            st = sets[best]
        return dict(st.agent_state)

    ctrl_ref: dict = {}

    def sets_intersect(zone: str, a: frozenset, b: frozenset) -> bool:
        return _intersect(ctrl_ref["c"], zone, a, b)

    sw = c.switching
    sup = Supervisor(zones=agents, zone_states=zone_states, detector=detector, steps=sw.steps,
                     hold_steps=sw.hold_steps, mode=sw.mode, sets_intersect=sets_intersect)
    H = int(round(c.prediction_horizon / dt))
    u0 = initial_values(scenario, network)
    u0_m = np.zeros(len(boosters))
    to_scen = np.array([boosters.index(b) for b in bids], dtype=np.int64)
    u0_m[to_scen] = u0
    ctrl = DSSRFMPC(scenario=scenario, settings=c, sets=sets, agents=agents,
                    agent_boosters={_agent_name(g): g for g in groups}, boosters=boosters, dt=dt,
                    H=H, u_init_model=u0_m, to_scenario=to_scen, monitored=list(mon),
                    supervisor=sup, zone_factory=zone_factory,
                    price_active=bool(context.get("coop_prices", c.cooperation.prices)))
    ctrl_ref["c"] = ctrl
    ctrl.stats["uncontrolled_nodes"] = {st.info.name: st.info.uncontrolled for st in sets.values()}
    return ctrl


def _intersect(ctrl: DSSRFMPC, zone: str, a: frozenset, b: frozenset) -> bool:
    """``switching: auto``: do the robustly feasible sets (offset boxes, thesis 4.2) of the old
    and new controllers of ``zone`` intersect at the current step, on the nodes of either?
    Emergency or idle controllers have no such set: soft (False), unless both are idle."""
    from dwqc_cli.control.feasibility import offset_boxes
    sa, sb = ctrl._set(a), ctrl._set(b)
    qa, qb = sa.qps.get(zone), sb.qps.get(zone)
    if qa is None and qb is None:
        return sa.agent_state.get(zone) == sb.agent_state.get(zone)
    if qa is None or qb is None:
        return False
    nodes = tuple(dict.fromkeys(list(qa.zone.nodes) + list(qb.zone.nodes)))
    k0 = getattr(ctrl, "_k0", 0)
    c = ctrl.settings
    Hf = max(1, int(round(min(c.feasibility_horizon, c.prediction_horizon) / ctrl.dt)))
    u_ref = ctrl.u_hist[k0 - 1] if k0 > 0 else ctrl.u_init_model
    bmap = {x.node: x for x in ctrl.scenario.boosters}
    z = Zone(zone, qa.zone.boosters, nodes)
    umin = np.array([bmap[x].u_min for x in z.boosters])
    umax = np.array([bmap[x].u_max for x in z.boosters])
    lo = np.array([ctrl.scenario.band_of(n).low for n in nodes])
    hi = np.array([ctrl.scenario.band_of(n).high for n in nodes])
    eps = np.full(len(nodes), float(c.safety_zone) if not isinstance(c.safety_zone, str) else 0.03)
    boxes = []
    for st in (sa, sb):
        m = st.model
        try:
            box = offset_boxes(m, z, k0, Hf, max(1, c.move_blocking), u_ref, umin, umax,
                               lo + eps, hi - eps)
        except SolverError:      # a node this controller cannot influence: unbounded offset
            box = np.full((len(nodes), 2), np.nan)
        nz = [m.nodes.index(n) for n in nodes]
        tb = _TermBlock(m.terms, np.array(nz), np.zeros(0, dtype=np.int64), m.n_inputs, 1,
                        np.zeros(1, dtype=np.int64), 1)
        yref = m.free[k0][nz] + tb.one_step(k0, np.tile(u_ref, (max(k0, 1), 1)))
        boxes.append((yref + box[:, 0], yref + box[:, 1]))
    (la, ha), (lb, hb) = boxes
    if np.any(np.isnan(la) | np.isnan(ha) | np.isnan(lb) | np.isnan(hb)):
        ok = False
    else:
        ok = bool(np.all(np.maximum(la, lb) <= np.minimum(ha, hb)))
    ctrl.stats.setdefault("sets_intersect", []).append(
        {"time_s": k0 * ctrl.dt, "zone": zone, "from": sa.info.name, "to": sb.info.name,
         "intersect": ok})
    return ok


_base_rfmpc = _BUILDERS.get("rfmpc")


@register("rfmpc")
def build(scenario: Scenario, network, **context: Any):
    """``rfmpc``: mode 'distributed' is DSSRFMPC; 'centralized'/'decentralized' the issue-5
    controller."""
    if scenario.controller.mode == "distributed":
        return build_dssrfmpc(scenario, network, **context)
    return _base_rfmpc(scenario, network, **context)
