"""Distributed softly switched robustly feasible MPC (DSSRFMPC; thesis 2.3.3, 4.3.2, ch. 5, 6.4).

``controller: {type: rfmpc, mode: distributed}``. Before the run, for every operational state
the scenario implies (``normal``, each plant fault, overlapping faults) the controllers are made
ready: the state's model and its partition (zones, controls, zone states), both handed over by the
pipeline (:class:`~dwqc_cli.control.inputs.ControllerInputs`)
and, per agent, a zone QP on that model. Agents are fixed over the run — one per booster
(``agents: zone``) or one per region, the connected groups of boosters sharing controlled nodes
in *any* state (``agents: region``) — while their nodes, models and operational state change
with the plant's state.

Each control step:

1. bias feedback per state model (:class:`~dwqc_cli.control.estimation.OutputBias`; after a
   detected repair the returned-to state's bias washes out over its model's memory);
2. the fault management unit (oracle or residual detector) and the supervisory unit
   (:class:`~dwqc_cli.control.supervisor.Supervisor`) give every agent its state and switching
   phase;
3. per agent: ``hold`` — the last agreed trajectory (shifted) is applied and exchanged;
   ``blend`` — the blended QP of the old and new controllers with weight omega
   (:class:`~dwqc_cli.control.switching.BlendQP`, eqs. 5.14-5.15); ``steady`` — the current
   state's zone QP (an emergency agent whose water still reaches controlled nodes too: it
   keeps serving them); emergency with nothing left to control — the emergency strategy for
   the boosters whose path is cut or that served only the cut-off area, the value applied
   when the emergency began for those whose water still reaches nodes of their normal zone
   (label ``emergency:off+hold``); the strategy is (``off``: no injection, ``hold``: last
   value, ``constant``: ``emergency.value``), blended by omega with the old controller's plan
   while switching softly; idle agents (no node to control) hold their boosters;
4. adaptive cooperation: an agent whose controller changed since the last step starts the
   exchange with its predicted trajectory under its new controller (one solve given the
   others' agreed trajectories) instead of its last agreed one; then cooperative sweeps
   (:func:`~dwqc_cli.control.cooperation.cooperate`), upstream agents first (those whose
   chlorine reaches a downstream SETPOINT booster's inflow), until the tolerance or the
   iteration cap. With ``cooperation.prices`` the upstream agents also pay the downstream
   active rows' current multipliers (damped, :class:`~dwqc_cli.control.cooperation.ActivePrices`)
   per mg/L of inflow they cause,
   so that a fixed point satisfies the centralised QP's optimality conditions. With
   ``cooperation.coupled_inputs`` (Stewart et al. 2010, coupled input constraints) such an
   upstream agent instead also plans the downstream SETPOINT boosters it feeds, over their
   nodes and active rows, and applies only its own boosters: its QP then sees what its inflow
   costs downstream, the downstream agents' best responses agree with its plan, and one
   sweep reaches the centralised optimum (its QP grows by its downstream neighbours');
5. optional diagnostic (``cooperation.compare_centralized``): the centralised QP of the same
   step, solved to 1e-6, and the ratio of the two plans' centralised objectives
   (:func:`~dwqc_cli.control.cooperation.global_cost`).

:meth:`DSSRFMPC.make_step` is that algorithm, one method per phase (:meth:`~DSSRFMPC._hold`,
:meth:`~DSSRFMPC._blend`, :meth:`~DSSRFMPC._emergency`, :meth:`~DSSRFMPC._steady`), then the
exchange (:meth:`~DSSRFMPC._exchange`) and the records. The set-up per operational state is in
:mod:`dwqc_cli.control.agents`.

Outputs (:meth:`DSSRFMPC.outputs`): ``states.parquet`` (time_s, zone, state, controller, omega, iterations, phase,
previous, faults), ``cooperation.parquet`` (per step), and in ``kpis.json`` the
``switching_events``, ``operational_state_events`` and ``unserved_nodes`` (nodes of emergency
zones that no booster can serve, with their time and measured out-of-band time).

Long because the per-step algorithm is one class whose phases share the step's state (the
set-up per state, cooperation, switching and feasibility live in their own modules).
"""


from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dwqc_cli.config.bands import SETPOINT_PASS_TOL
from dwqc_cli.config.models import RFMPCSettings, Scenario
from dwqc_cli.control.agents import QPFactory, StateSet, UnservedLog
from dwqc_cli.control.base import ControllerOutputs
from dwqc_cli.control.cooperation import (ActivePrices, CoopAgent, agent_pool, compare_centralized,
                                          cooperate, cooperation_summary, decentralize,
                                          flow_levels, plan_deps)
from dwqc_cli.control.estimation import OutputBias, held_inputs, model_inputs
from dwqc_cli.control.feasibility import sets_intersect
from dwqc_cli.control.rfmpc import NEAR_TERM_S, SLACK_TOL, needs_slack_within
from dwqc_cli.control.supervisor import Supervisor
from dwqc_cli.control.switching import BlendQP, ramp_box, ramp_steps
from dwqc_cli.control.trust import plan_drift, repair_box
from dwqc_cli.control.zoneqp import ZoneQP, ZoneSolution
from dwqc_cli.errors import ScenarioError



@dataclass
class _Step:
    """What the phases of one control step share."""

    k0: int
    u_past: np.ndarray            # (k0, B) applied inputs (the initial values at k0 = 0)
    last: np.ndarray              # (B,) inputs applied last
    plan0: np.ndarray             # (H, B) the iterate the exchange starts from
    status: dict                  # agent -> supervisor status
    ups: dict                     # agent -> agents upstream of it (sweep order)
    preview: np.ndarray | None    # (H, B) the switching agents' new controllers' plans
    used: set = field(default_factory=set)            # ids of zone QPs solved this step
    iterating: list = field(default_factory=list)     # CoopAgent
    labels: dict = field(default_factory=dict)        # agent -> controller label
    nodes: dict = field(default_factory=dict)         # agent -> nodes its QP covers


@dataclass
class DSSRFMPC:
    """The distributed softly switched RFMPC (see the module docstring)."""

    scenario: Scenario
    settings: RFMPCSettings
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
    qp_factory: QPFactory
    safety_zone: dict                 # mg/L per monitored node, as resolved
    drives_boosters: bool = True
    ramp: bool = True                 # soft switching as a monotone ramp (switching.ramp_box)
    price_active: bool = False        # upstream agents price downstream active rows (cooperation.prices)
    warnings: list = field(default_factory=list)
    setpoint: np.ndarray | None = None          # scenario booster k is SETPOINT
    booster_node_idx: np.ndarray | None = None  # scenario booster k -> network node index
    idle: Any = None                  # actuators.IdleHold: boosters passing no water hold
    plan_miss: np.ndarray | None = None   # (K+1, n): the normal model's miss of the plan's
    #                                       EPANET response (control.trust.plan_miss)
    free_plan: np.ndarray | None = None   # (K, B) model order: the plan the boosters in no
    #                                       agent play while no fault is known (pinned ones)
    plan_u: np.ndarray | None = None      # (K, B) scenario order: the plan, for the box after
    #                                       a repair (control.trust.repair_box)

    def __post_init__(self) -> None:
        B = len(self.boosters)
        self.n_steps = min(s.model.n_steps for s in self.sets.values())
        self.u_hist = np.zeros((self.n_steps, B))
        self.passed = np.zeros((self.n_steps, B), dtype=bool)   # SETPOINT passed its inflow
        self.applied = np.zeros((self.n_steps, B))              # what was applied
        self.estimators = {k: OutputBias(s.model, self.monitored, self.settings.feedback_gain)
                           for k, s in self.sets.items()}
        self.cols = {a: np.array([self.boosters.index(b) for b in self.agent_boosters[a]])
                     for a in self.agents}
        in_agent = np.zeros(B, dtype=bool)
        for a in self.agents:
            in_agent[self.cols[a]] = True
        self.fixed_cols = np.nonzero(~in_agent)[0]
        self.groups = [tuple(self.agent_boosters[a]) for a in self.agents]
        self.plan: np.ndarray | None = None
        self._k0 = 0
        self._labels: dict[str, str] = {}
        self._prices = ActivePrices(self.H)
        self._dep_cache: dict[int, np.ndarray] = {}
        self._blends: dict[tuple, BlendQP] = {}       # (agent, old QP id, new QP id) -> the
        #                                               blend of the switch under way
        self._emerg_hold: dict[str, np.ndarray] = {}
        c = self.settings.cooperation
        self.tolerance = max(c.tolerance, 10.0 * self.settings.solver_tolerance)
        self._stats_lock = threading.Lock()
        self.stats: dict = {"solve_ms": [], "iterations": [], "infeasible_steps": 0,
                            "infeasible_steps_next_hour": 0,
                            "mode": self.settings.mode, "agents_by": self.settings.agents,
                            "agents": {a: list(self.agent_boosters[a]) for a in self.agents},
                            "states": {s.info.name: {"faults": sorted(k),
                                                     "agent_state": s.agent_state,
                                                     "nodes": s.own_nodes}
                                       for k, s in self.sets.items()},
                            "horizon_steps": self.H,
                            "move_blocking": self.settings.moves_every(self.dt),
                            "switching": {"mode": self.settings.switching.mode,
                                          "steps": self.settings.switching.steps,
                                          "hold_steps": self.settings.switching.hold_steps},
                            "fault_detection": self.settings.fault_detection.mode,
                            "emergency_strategy": self.settings.emergency.strategy,
                            "cooperation_tolerance_mg_L": self.tolerance,
                            "adaptive_presolves": 0, "blend_solves": 0, "blend_setups": 0,
                            "repair_box_steps": 0,
                            "safety_zone_mg_L": dict(self.safety_zone)}
        self.coop_rows: list[dict] = []
        self.supervisor_rows: list[dict] = []
        self._unserved = UnservedLog(self.scenario, self.dt)
        self._k_last = -1
        self.supervisor.sets_intersect = self.sets_intersect

    # -- the state of the plant, per operational state ------------------------------------
    def _set(self, faults: frozenset) -> StateSet:
        """The controllers of ``faults``; an unknown combination gets the largest known state
        contained in it."""
        if faults in self.sets:
            return self.sets[faults]
        best = max((k for k in self.sets if k <= faults), key=len, default=frozenset())
        return self.sets[best]

    def sets_intersect(self, zone: str, a: frozenset, b: frozenset) -> bool:
        """``switching: auto``: do the robustly feasible sets of the old and new controllers of
        ``zone`` intersect at the current step? Emergency or idle controllers have no such
        set: soft (False), unless both are idle."""
        sa, sb = self._set(a), self._set(b)
        qa, qb = sa.qps.get(zone), sb.qps.get(zone)
        if qa is None and qb is None:
            ok = sa.agent_state.get(zone) == sb.agent_state.get(zone)
        elif qa is None or qb is None:
            ok = False
        else:
            k0 = self._k0
            u_ref = self.u_hist[k0 - 1] if k0 > 0 else self.u_init_model
            ok = sets_intersect(sa.model, sb.model, qa, qb, self.scenario, self.settings,
                                self.safety_zone, k0, u_ref)
        self.stats.setdefault("sets_intersect", []).append(
            {"time_s": self._k0 * self.dt, "zone": zone, "from": sa.info.name, "to": sb.info.name,
             "intersect": ok})
        return ok

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _off(st: StateSet, a: str) -> bool:
        """Does agent ``a`` run the emergency strategy in state ``st``? Only an emergency agent
        with no node left to serve (its path is cut, or it served only the cut-off area); one
        whose water still reaches controlled nodes keeps serving them with its zone QP on the
        state's model (:func:`~dwqc_cli.control.agents.state_set`)."""
        return st.agent_state.get(a) == "emergency" and st.qps.get(a) is None

    def _key(self, faults: frozenset) -> frozenset:
        return self._set(faults).info.faults

    def _bias(self, key: frozenset, k0: int) -> np.ndarray:
        """The output bias of state ``key``'s model over the horizon ((n,) or (H, n), mg/L);
        the fault-free state's with the plan's drift (:func:`~dwqc_cli.control.trust.plan_drift`)
        until the first known fault."""
        b = self.estimators[key].at(k0, self.H)
        if not key and self.plan_miss is not None:
            b = b + plan_drift(self.plan_miss, k0, self.H)
        return b

    def _state_change(self, k0: int, before: frozenset, known: frozenset) -> None:
        """A newly assessed fault set: the left state's bias keeps its pre-fault anchor; a state
        returned to (a detected repair) washes its bias out over its model's memory
        (:class:`~dwqc_cli.control.estimation.OutputBias`)."""
        old, new = self._key(before), self._key(known)
        if old != new:
            self.plan_miss = None           # the plan's plant run is not this plant's any more
            self.estimators[old].leave()
            self.estimators[new].returned(k0)
            for qp in self.sets[frozenset()].qps.values() if frozenset() in self.sets else ():
                if qp is not None:      # the plan's plant run no longer describes the plant
                    qp.plan_band = False

    def _emergency_plan(self, a: str, last: np.ndarray, st: StateSet) -> np.ndarray:
        """(H, agent's boosters) of an emergency agent with nothing to control in ``st``: the
        strategy, except that a booster whose water still reaches nodes of its normal zone
        (the state's partition: impact) keeps serving them at the value it applied when the
        emergency began (no 'off' where the path is intact)."""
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
        reach = st.reaches.get(a)
        if reach is not None and reach.any():
            val = np.where(reach, self._emerg_hold.setdefault(a, last[cols].copy()), val)
        return np.tile(val, (self.H, 1))

    def _deps(self, qp: ZoneQP) -> np.ndarray:
        d = self._dep_cache.get(id(qp))
        if d is None:
            d = self._dep_cache[id(qp)] = plan_deps(qp)
        return d

    def _record_solve(self, sol: ZoneSolution) -> None:
        with self._stats_lock:
            self.stats["solve_ms"].append(sol.qp.solve_ms)
            self.stats["iterations"].append(sol.qp.iterations)

    def _qp_solver(self, qp: ZoneQP, key: frozenset, step: _Step, priced: tuple | None = None):
        """An agent's solve(plan, it) on its zone QP. ``priced`` (prediction terms, downstream
        booster indices): the inflow of downstream SETPOINT boosters depends on this agent's
        moves; their active rows' current prices (the downstream QPs' multipliers: the rise of
        their optimal cost per mg/L of inflow) enter this agent's cost as a linear term, so
        that at a fixed point the agents' optimality conditions are the centralised QP's."""
        k0, u_past = step.k0, step.u_past

        def solve(plan: np.ndarray, it: int) -> ZoneSolution:
            if id(qp) in step.used:
                qp.resolve_same_step()      # same step: no second shift of the warm start
            step.used.add(id(qp))
            b = self._bias(key, k0)[..., qp.nz]
            data = None
            if priced is not None:
                lin = self._prices.linear_term(priced[0], priced[1], k0, u_past, plan, qp.nv)
                if lin is not None:
                    data = qp.step_data(k0, u_past, b, plan)
                    data["q"] = data["q"].copy()
                    data["q"][:qp.nv] += lin
            sol = qp.solve(k0, u_past, bias=b, u_others=plan, data=data)
            if qp.Na:
                self._prices.publish(qp, sol)
            self._record_solve(sol)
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

    def _new_state_preview(self, step: _Step) -> np.ndarray:
        """Where the new controllers of the agents being switched softly will take their
        boosters: each blending agent's new-state QP solved alone, upstream first, given the
        previews of the others (they switch together: at the engage step each meets the
        others' new controllers, not their old plans) and the rest's agreed plans. The
        ramp of each blend step aims at its agent's preview at the engage step. Without
        exchange (``cooperation.exchange: false``) each sees the others at their last
        values instead."""
        exchange = self.settings.cooperation.exchange
        plan = step.plan0.copy()
        last = step.last
        hold = np.tile(last, (self.H, 1))
        todo = []
        for a in self.agents:
            st = step.status[a]
            if st.phase != "blend":
                continue
            cur = self._set(st.faults)
            qp = cur.qps.get(a)
            if self._off(cur, a):                          # it will apply the strategy
                plan[:, self.cols[a]] = self._emergency_plan(a, last, cur)
            elif qp is None:                               # idle: it will hold
                plan[:, self.cols[a]] = last[self.cols[a]]
            else:
                todo.append((a, cur, qp))
        lv = flow_levels([a for a, _, _ in todo], step.ups)
        for a, cur, qp in sorted(todo, key=lambda t: lv[t[0]]):
            sol = qp.solve(step.k0, step.u_past, bias=self._bias(cur.info.faults, step.k0)[..., qp.nz],
                           u_others=plan if exchange else hold)
            step.used.add(id(qp))
            plan[:, self.cols[a]] = sol.U
        return plan

    # -- the step (thesis Algorithm 5.1 with cooperation) ----------------------------------
    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        """Booster values (scenario order, mg/L) for the step starting at ``time_s``."""
        t_step = time.perf_counter()
        k0, y, status = self.observe(time_s, measurements)
        return self.act(k0, time_s, y, status, measurements, t_step)

    def held_response(self, k0: int, booster: int, value: float) -> np.ndarray | None:
        """The normal state model's change of the monitored chlorine at step ``k0`` (after
        :meth:`observe`) had scenario booster ``booster`` been held at ``value`` (mg/L) since
        the start: (M,) mg/L in measurement order, None without a normal state (the governor's
        evidence after a repair)."""
        est = self.estimators.get(frozenset())
        if est is None:
            return None
        col = int(self.to_scenario[booster])
        u = self.u_hist[:k0]
        return est.change(k0, u, held_inputs(u, self.passed[:k0], col, value,
                                             self.applied[:k0], est.inflow,
                                             since=k0 - int(est.memory.max(initial=1))))

    def observe(self, time_s: float, measurements: Any) -> tuple[int, np.ndarray, dict]:
        """Step bookkeeping: the applied inputs into the history, every state model's bias,
        the fault management and supervisory units. Returns (k0, measured chlorine, each
        agent's supervisor status)."""
        k0 = int(round(time_s / self.dt))
        if k0 >= self.n_steps - 1:
            raise ScenarioError(f"the models cover {self.n_steps} control steps; the run asks "
                                f"for step {k0}", fix="identify with the scenario's duration + horizon")
        if k0 > 0:
            applied = np.asarray(measurements.injection, dtype=float)
            model_u = applied
            if self.setpoint is not None and self.booster_node_idx is not None:
                model_u = model_inputs(applied, measurements, self.setpoint,
                                       self.booster_node_idx)
            self.u_hist[k0 - 1][self.to_scenario] = model_u
            self.passed[k0 - 1][self.to_scenario] = model_u > applied + SETPOINT_PASS_TOL
            self.applied[k0 - 1][self.to_scenario] = applied
        y = np.asarray(measurements.chlorine, dtype=float)
        for est in self.estimators.values():
            est.update(k0, self.u_hist[:k0], y)
        self._k0 = k0
        before = self.supervisor.known
        status = self.supervisor.update(k0, time_s, measurements)
        self._state_change(k0, before, self.supervisor.known)
        return k0, y, status

    def act(self, k0: int, time_s: float, y: np.ndarray, status: dict, measurements: Any,
            t_step: float) -> np.ndarray:
        """The agents' phases, the exchange and the records of step ``k0`` (after
        :meth:`observe`); booster values, scenario order, mg/L."""
        step = self._begin(k0, status)
        for a in self.agents:
            phase = status[a].phase
            if phase == "hold":
                self._hold(step, a)
            elif phase == "blend":
                self._blend(step, a)
            elif self._off(self._set(status[a].faults), a):
                self._emergency(step, a)
            else:
                self._steady(step, a)
        res = self._exchange(step)
        # a switch's blend QP serves that switch only: dropped when its zone stops blending
        for key in [k for k in self._blends if status[k[0]].phase != "blend"]:
            self.stats["blend_setups"] += self._blends.pop(key).setups
        self.plan = res.plan
        self._labels = step.labels
        u_model = step.last.copy()
        u_model[self.fixed_cols] = step.plan0[0, self.fixed_cols]   # (held, or the plan)
        for a in self.agents:
            u_model[self.cols[a]] = res.plan[0, self.cols[a]]
        self._record(step, res, time_s, y, t_step)
        u_out = u_model[self.to_scenario]
        est = self.estimators.get(frozenset()) if self.plan_u is not None else None
        if est is not None and est.returns and not self.supervisor.known:
            boxed = repair_box(est, k0, u_out, self.plan_u, self.u_init_model[self.to_scenario])
            self.stats["repair_box_steps"] += int(np.any(np.abs(boxed - u_out) > 1e-9))
            u_out = boxed
        return self.idle.step(k0, u_out, measurements, self.stats) if self.idle else u_out

    def _begin(self, k0: int, status: dict) -> _Step:
        """The step's shared data: the shifted last plan, the prices, the sweep order and (while
        some agent blends) the preview of the new controllers."""
        u_past = self.u_hist[:k0] if k0 > 0 else self.u_init_model[None, :]
        last = u_past[-1].copy()
        if self.plan is None:
            plan0 = np.tile(last, (self.H, 1))
        else:
            plan0 = np.vstack([self.plan[1:], self.plan[-1:]])
            plan0[:, self.fixed_cols] = last[self.fixed_cols]
        if self.free_plan is not None and not self.supervisor.known:
            fp, fixed = self.free_plan, self.fixed_cols     # the pinned boosters play the plan
            plan0[:, fixed] = fp[np.minimum(np.arange(k0, k0 + self.H), fp.shape[0] - 1)][:, fixed]
        # last step's active-row prices, shifted one step, start this step's first sweep;
        # only agents that run their steady QP this step keep publishing them
        steady_cols = {int(j) for a in self.agents if status[a].phase not in ("hold", "blend")
                       for j in self.cols[a]}
        self._prices.shift(keep=steady_cols)
        step = _Step(k0=k0, u_past=u_past, last=last, plan0=plan0, status=status,
                     ups=self._upstream(status), preview=None)
        if self.ramp and any(status[a].phase == "blend" for a in self.agents):
            step.preview = self._new_state_preview(step)
        return step

    def _hold(self, step: _Step, a: str) -> None:
        """Just assessed, switching (Algorithm 5.1, hold): the last agreed trajectory, shifted
        (``plan0``'s rows as they are), applied and exchanged; no solve."""
        step.labels[a] = "hold"

    def _emergency(self, step: _Step, a: str) -> None:
        """Emergency zone, steady: the emergency strategy (no injection, hold, constant)."""
        cur = self._set(step.status[a].faults)
        reach = cur.reaches.get(a)
        step.labels[a] = (f"emergency:{self.settings.emergency.strategy}"
                          + ("+hold" if reach is not None and reach.any() else ""))
        step.plan0[:, self.cols[a]] = self._emergency_plan(a, step.last, cur)

    def _steady(self, step: _Step, a: str) -> None:
        """The current state's zone QP (or, with coupled inputs, the augmented one)."""
        st = step.status[a]
        cur = self._set(st.faults)
        cols = self.cols[a]
        self._emerg_hold.pop(a, None)
        qp = cur.qps.get(a)
        if qp is None:
            step.labels[a] = "idle"
            step.plan0[:, cols] = step.last[cols]
            return
        step.labels[a] = cur.info.name
        aug = cur.coupled.get(a)
        # only while the downstream agents run their steady QPs too (a blending or held one
        # follows its ramp or last plan, not the controller the copy assumes)
        if aug is not None and all(step.status[o].phase not in ("hold", "blend") for o in aug[2]):
            base = self._qp_solver(aug[0], cur.info.faults, step)

            def solve(plan, it, base=base, own=aug[1]):
                s = base(plan, it)
                U = s.U[:, own]
                return ZoneSolution(U[0].copy(), U, s.Y, s.slack, s.active_slack, s.qp)
            step.iterating.append(CoopAgent(a, cols, solve, deps=self._deps(aug[0])))
            step.nodes[a] = set(aug[0].zone.nodes)
            return
        priced = self.price_active and cur.prices.get(a) is not None
        solver = self._qp_solver(qp, cur.info.faults, step,
                                 priced=cur.prices.get(a) if priced else None)
        # the QP reads the others' plans through its terms; with prices it also reads the
        # downstream prices, which change with the downstream plans: no shortcut then
        step.iterating.append(CoopAgent(a, cols, solver, deps=None if priced else self._deps(qp)))
        step.nodes[a] = set(qp.zone.nodes)

    def _blend(self, step: _Step, a: str) -> None:
        """Soft switching (eqs. 5.14-5.15): the blended QP of the old and new controllers at
        omega, its first move ramped towards the new controller's preview; with an emergency
        on either side, the other side's plan blended with the emergency strategy."""
        st = step.status[a]
        cur, prev = self._set(st.faults), self._set(getattr(st, "previous_faults", st.faults))
        cols, w = self.cols[a], st.omega
        old_qp, new_qp = prev.qps.get(a), cur.qps.get(a)
        cur_em, old_em = self._off(cur, a), self._off(prev, a)
        step.labels[a] = f"blend {prev.info.name}->{cur.info.name}"
        if cur_em or old_em:
            e_plan = self._emergency_plan(a, step.last, cur if cur_em else prev)
            side = old_qp if cur_em else new_qp
            if side is None:
                step.plan0[:, cols] = e_plan
                return
            base = self._qp_solver(side, prev.info.faults if cur_em else cur.info.faults, step)
            wq = (1.0 - w) if cur_em else w

            def solve(plan, it, base=base, e_plan=e_plan, wq=wq):
                s = base(plan, it)
                U = wq * s.U + (1.0 - wq) * e_plan
                return ZoneSolution(U[0].copy(), U, s.Y, s.slack, s.active_slack, s.qp)
            step.iterating.append(CoopAgent(a, cols, solve))
            step.nodes[a] = set(side.zone.nodes)
            return
        if old_qp is None and new_qp is None:
            step.plan0[:, cols] = step.last[cols]
            return
        key = (a, id(old_qp), id(new_qp))
        blend = self._blends.get(key)
        if blend is None:
            blend = self._blends[key] = BlendQP(old_qp, new_qp)
        box = None
        if self.ramp:
            # monotone ramp towards where the new controller plans to be when it takes over
            # (its preview at the engage step, so that the ramp also absorbs the move it would
            # make then); an idle one holds
            if new_qp is not None:
                steps_left = ramp_steps(w, self.settings.switching.steps)
                u_new = step.preview[min(steps_left - 1, self.H - 1), cols]
                self.stats["ramp_solves"] = self.stats.get("ramp_solves", 0) + 1
            else:
                u_new = step.last[cols]
            box = ramp_box(step.last[cols], u_new, w, self.settings.switching.steps)
        b_old = self._bias(prev.info.faults, step.k0)[..., old_qp.nz] if old_qp is not None else None
        b_new = self._bias(cur.info.faults, step.k0)[..., new_qp.nz] if new_qp is not None else None

        def solve(plan, it, blend=blend, box=box, b_old=b_old, b_new=b_new, w=w):
            s = blend.solve(step.k0, step.u_past, b_old, b_new, plan, w, first_box=box)
            with self._stats_lock:
                self.stats["blend_solves"] += 1
            self._record_solve(s)
            return s
        # the blend reads the others' plans through both controllers' terms; the ramp box is
        # fixed for the step
        deps = np.unique(np.concatenate([self._deps(q) for q in (old_qp, new_qp) if q is not None]))
        step.iterating.append(CoopAgent(a, cols, solve, deps=deps))
        step.nodes[a] = set(blend.nodes)

    def _exchange(self, step: _Step):
        """Adaptive cooperation: agents whose controller changed start from their predicted
        trajectory under it; then the cooperative sweeps (or, without exchange, one pass)."""
        levels = flow_levels([ag.name for ag in step.iterating], step.ups)
        for ag in step.iterating:
            ag.level = levels[ag.name]
        for ag in step.iterating:        # (all levels set first: the test reads the others')
            # averaged update only when sharing a node with an agent of the same level (Jacobi);
            # averaging the plans of priced agents as well was measured slower and no closer
            ag.coupled = any(step.nodes[ag.name] & step.nodes[o.name]
                             for o in step.iterating if o.name != ag.name and o.level == ag.level)
        changed = [ag for ag in step.iterating if self._labels.get(ag.name) != step.labels.get(ag.name)]
        c = self.settings.cooperation
        if changed and self.plan is not None and c.exchange:
            for ag in changed:
                s = ag.solve(step.plan0, 0)
                step.plan0[:, ag.cols] = s.U
                self.stats["adaptive_presolves"] += 1
        if c.exchange:
            return cooperate(step.iterating, step.plan0, self.tolerance, c.max_iterations,
                             c.relaxation, pool=agent_pool())
        return decentralize(step.iterating, step.plan0, np.tile(step.last, (self.H, 1)),
                            pool=agent_pool())

    # -- records ---------------------------------------------------------------------------
    def _record(self, step: _Step, res, time_s: float, y: np.ndarray, t_step: float) -> None:
        bad = [n for ag in step.iterating for n in _bad_nodes(res.solutions.get(ag.name))]
        if bad:
            self.stats["infeasible_steps"] += 1
            self.stats["infeasible_steps_next_hour"] += int(any(
                needs_slack_within(s.slack, NEAR_TERM_S / self.dt)
                for s in res.solutions.values() if s is not None))
        row = {"time_s": float(time_s), "iterations": res.iterations, "converged": res.converged,
               "agents_iterating": len(step.iterating),
               "last_delta_mg_L": res.deltas[-1] if res.deltas else 0.0,
               "step_ms": 0.0, "cost": np.nan, "cost_centralized": np.nan,
               "cost_centralized_at_tolerance": np.nan}
        if self.settings.cooperation.compare_centralized:
            self._compare(row, self._set(self.supervisor.known), step, res.plan)
        row["step_ms"] = (time.perf_counter() - t_step) * 1e3
        self.coop_rows.append(row)
        for a in self.agents:
            cur = self._set(step.status[a].faults)
            self._unserved.add(a, cur.unserved.get(a, []), cur.info.name, time_s, y)
        for a in self.agents:
            st = step.status[a]
            cur = self._set(st.faults)
            self.supervisor_rows.append({
                "time_s": float(time_s), "zone": a, "state": cur.agent_state.get(a, "normal"),
                "controller": step.labels.get(a, "idle"), "omega": float(st.omega),
                "iterations": int(res.iterations), "phase": st.phase, "previous": st.previous,
                "faults": ",".join(sorted(st.faults))})
        self._k_last = step.k0

    def _compare(self, row: dict, st: StateSet, step: _Step, plan: np.ndarray) -> None:
        """``cooperation.compare_centralized``: the centralised QP of the same step and the
        centralised objective of each plan, into ``row``."""
        if st.central is None:
            st.central = self.qp_factory.central(st, self.groups, "central")
            st.central_tol = self.qp_factory.central(st, self.groups, "central_tol", accurate=False)
        if st.central is not None:
            row.update(compare_centralized(st.central, st.central_tol, step.k0, step.u_past,
                                           self._bias(st.info.faults, step.k0)[..., st.central.nz],
                                           step.plan0, plan, float(self.settings.slack_penalty)))

    # -- outputs ---------------------------------------------------------------------------
    def summary(self) -> dict:
        """Cooperation statistics (:func:`~dwqc_cli.control.cooperation.cooperation_summary`)."""
        return cooperation_summary(self.coop_rows)

    def unserved(self) -> list[dict]:
        """Nodes of emergency zones that no booster could serve (:class:`UnservedLog`)."""
        return self._unserved.records()

    def outputs(self) -> ControllerOutputs:
        """states.parquet, cooperation.parquet and the kpis.json entries of the run."""
        import pandas as pd

        self.stats["blend_setups"] += sum(b.setups for b in self._blends.values())
        self._blends.clear()
        summary = self.summary()
        self.stats.update(summary)
        tables = {}
        if self.supervisor_rows:
            tables["states.parquet"] = (pd.DataFrame(self.supervisor_rows), {"units": {"time_s": "s"}})
        if self.coop_rows:
            tables["cooperation.parquet"] = (pd.DataFrame(self.coop_rows),
                                             {"units": {"time_s": "s", "step_ms": "ms"}})
        ev = self.supervisor.events
        kpis = {"switching_events": [e for e in ev if e.get("event") != "assessed"],
                "operational_state_events": [e for e in ev if e.get("event") == "assessed"],
                "unserved_nodes": self.unserved()}
        return ControllerOutputs(tables=tables, kpis=kpis,
                                 solver={**summary, "blend_setups": self.stats["blend_setups"]},
                                 warnings=list(self.warnings))


def _bad_nodes(sol) -> list:
    if sol is None or not sol.slack.size:
        return []
    return list(np.nonzero(sol.slack.max(axis=0) > SLACK_TOL)[0])
