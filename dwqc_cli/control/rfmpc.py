"""Robustly feasible MPC in closed loop (``controller.type: rfmpc``; thesis ch. 4, 6.3).

``mode: centralized`` — one QP over every controlled monitored node and every booster that
acts on one (the others hold their initial value).
``mode: decentralized`` — one independent QP per agent (a region of boosters that share
controlled nodes, or one booster's zone, see ``agents``); an agent assumes the other agents'
boosters hold their last applied values (no exchange). ``distributed`` is the DSSRFMPC
(:mod:`dwqc_cli.control.dssrfmpc`). With plant faults, both modes hand over to the same
agents' controllers of the identified fault-state models from a fault's assessment to the
normal state's re-engagement (:mod:`dwqc_cli.control.faultswitch`).

Each control step k0 (t = k0 * dt):

1. the input applied over the last step (``measurements.injection``) is appended to the
   history, and the output bias is updated (:class:`~dwqc_cli.control.estimation.OutputBias`);
   with a feedforward plan, the plan's drift along the horizon is added to it
   (:func:`~dwqc_cli.control.trust.plan_drift`); while the look-ahead ends before the
   evaluation window every booster plays the plan instead of steps 2-3;
2. every agent's QP (:class:`~dwqc_cli.control.zoneqp.ZoneQP`) is updated with the step's
   time-varying model terms, the free response + d, the other boosters' planned inputs, and
   solved warm-started from its shifted previous solution;
3. the first move of each agent is applied; boosters in no agent play the feedforward plan
   (without one they hold their initial value), among them every booster whose water reaches
   a node the model cannot judge (:func:`~dwqc_cli.control.trust.pin_blind`); for the model's
   memory after a detected repair every booster stays between its plan and its constant dose
   (:meth:`RFMPC.after_repair`, applied by :mod:`dwqc_cli.control.faultswitch`).

A step whose QP needs slack on the tightened band (beyond ``SLACK_TOL``) is *infeasible*: the
current initial output lies outside the robustly feasible set of that agent's controller; the
step, the nodes and the size of the slack are recorded. SETPOINT boosters found inactive
(measured outlet above the setpoint, i.e. the inflow exceeded it) are counted too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dwqc_cli.config.bands import SETPOINT_PASS_TOL, window_steps
from dwqc_cli.config.models import RFMPCSettings, Scenario
from dwqc_cli.control.actuators import IdleHold
from dwqc_cli.control.agents import agent_name, booster_groups
from dwqc_cli.control.base import ControllerOutputs
from dwqc_cli.planning.values import initial_values
from dwqc_cli.control.cooperation import agent_pool, reach_of, solve_concurrently
from dwqc_cli.control.estimation import OutputBias, held_inputs, model_inputs
from dwqc_cli.control.inputs import ControllerInputs
from dwqc_cli.control.trust import pin_blind, plan_drift, plan_miss, repair_box
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSolution, zone_settings
from dwqc_cli.errors import ScenarioError
from dwqc_cli.identify.model import StateModel

SLACK_TOL = 5e-4          # mg/L of band slack counted as infeasibility (solver tolerance ~1e-4)
NEAR_TERM_S = 3600.0      # s: slack needed within this head of the plan is the one that bites now
NEAR_WARN_STEPS, NEAR_WARN_SHARE = 3, 0.02   # near-term slack steps that make a warning


def needs_slack_within(slack: np.ndarray, steps: float, tol: float = SLACK_TOL) -> bool:
    """Does a plan's band slack (H, nodes) exceed ``tol`` within its first ``steps`` steps?
    (Slack far ahead in a 24 h plan is the model uncertainty growing with the horizon; slack in
    the next hour says the tightened band is out of reach now.)"""
    h = max(1, int(round(steps)))
    return bool(slack.size and slack[:h].max(initial=0.0) > tol)


def agents_of(controls: dict[str, list[str]], boosters: list[str], how: str) -> list[Zone]:
    """Agents from booster -> nodes: 'zone' = one per booster that controls something;
    'region' = connected groups of boosters sharing controlled nodes."""
    live = [b for b in boosters if controls.get(b)]
    groups = [(b,) for b in live] if how == "zone" else booster_groups([controls], live)
    return [Zone(agent_name(bs), tuple(bs),
                 tuple(dict.fromkeys(n for b in bs for n in controls[b]))) for bs in groups]


# --------------------------------------------------------------------------- controller

@dataclass
class Agent:
    zone: Zone
    qp: ZoneQP
    booster_cols: np.ndarray     # model booster indices of the zone
    node_cols: np.ndarray        # model node indices
    last: ZoneSolution | None = None


@dataclass
class RFMPC:
    """The closed-loop RFMPC controller (see module docstring)."""

    scenario: Scenario
    model: StateModel
    agents: list[Agent]
    settings: RFMPCSettings
    dt: float
    u_init_model: np.ndarray            # (B,) initial values in model booster order
    to_scenario: np.ndarray             # scenario booster k -> model booster index
    booster_node_idx: np.ndarray        # scenario booster k -> network node index
    setpoint: np.ndarray                # scenario booster k is SETPOINT
    safety_zone: dict[str, float]
    feasibility: Any = None             # FeasibilitySets or None
    drives_boosters: bool = True
    warnings: list[str] = field(default_factory=list)
    idle: Any = None                    # actuators.IdleHold: boosters passing no water hold
    free_plan: np.ndarray | None = None  # (K, B) model order: the feedforward plan the boosters
    #                                      in no agent play (None: they hold their initial value)
    plan_until: int = 0                 # steps before it: no judged step in the look-ahead,
    #                                     every booster plays free_plan (no QP)
    plan_miss: np.ndarray | None = None  # (K+1, n_outputs): the plan's EPANET chlorine minus
    #                                      the model's prediction of it (plan_miss, plan_drift)

    def __post_init__(self) -> None:
        B = self.model.n_inputs
        self.u_hist = np.zeros((self.model.n_steps, B))
        self.passed = np.zeros((self.model.n_steps, B), dtype=bool)   # SETPOINT passed inflow
        self.applied = np.zeros((self.model.n_steps, B))   # what was applied (model order)
        self.estimator = OutputBias(self.model, self.scenario.monitored_ids,
                                    self.settings.feedback_gain)
        self.stats: dict = {"solve_ms": [], "iterations": [], "infeasible_steps": 0,
                            "infeasible_steps_next_hour": 0,
                            "mode": self.settings.mode,
                            "agents": {a.zone.name: {"boosters": list(a.zone.boosters),
                                                     "nodes": list(a.zone.nodes)} for a in self.agents},
                            "horizon_steps": self.agents[0].qp.H if self.agents else 0,
                            "move_blocking": self.settings.moves_every(self.dt),
                            "solve_ms_per_agent": {a.zone.name: [] for a in self.agents},
                            "inactive_booster_steps": {}, "active_constraint_relaxed_steps": 0,
                            "infeasible_nodes": {}, "solver_status": {},
                            "safety_zone_mg_L": self.safety_zone, "plan_played_steps": 0,
                            "repair_box_steps": 0}
        self.record: list[dict] = []
        in_agent = {int(c) for a in self.agents for c in a.booster_cols}
        self._free_cols = np.array([int(c) for c in self.to_scenario if int(c) not in in_agent],
                                   dtype=np.int64)
        self._k_last = -1
        self._inactive_changed = False
        self._box: tuple | None = None      # (plan, constant), scenario order (after_repair)
        self.stats["warnings"] = list(self.warnings)

    @property
    def bias(self) -> np.ndarray:
        """The output-bias estimate (model outputs), mg/L."""
        return self.estimator.value

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        k0 = int(round(time_s / self.dt))
        model = self.model
        if k0 >= model.n_steps - 1:
            raise ScenarioError(f"the model covers {model.n_steps} control steps; the run asks for "
                                f"step {k0}", fix="identify with the scenario's duration + horizon")
        self.observe(k0, measurements)
        return self.act(k0, time_s, measurements)

    def observe(self, k0: int, measurements: Any) -> None:
        """Step ``k0``'s bookkeeping: the input applied over the last step into the history
        (SETPOINT boosters' model inputs), inactive boosters counted, the bias updated."""
        if k0 > 0:
            applied = np.asarray(measurements.injection, dtype=float)
            u = self.u_hist[k0 - 1]
            u[self.to_scenario] = model_inputs(applied, measurements, self.setpoint,
                                               self.booster_node_idx)
            self.passed[k0 - 1][self.to_scenario] = (
                u[self.to_scenario] > applied + SETPOINT_PASS_TOL)
            self.applied[k0 - 1][self.to_scenario] = applied
            self._check_inactive(k0, measurements, applied)
        self.estimator.update(k0, self.u_hist[:k0], np.asarray(measurements.chlorine, dtype=float))

    def act(self, k0: int, time_s: float, measurements: Any) -> np.ndarray:
        """Every agent's QP at step ``k0`` (after :meth:`observe`); the booster values
        (scenario order, mg/L)."""
        # hold-last plan for everyone, then each agent solves
        u_past = self.u_hist[:k0]
        last = u_past[-1] if k0 > 0 else self.u_init_model
        u_past_eff = u_past if k0 > 0 else self.u_init_model[None, :]
        H = self.agents[0].qp.H if self.agents else 1
        plan = np.tile(last, (H, 1))
        u_model = last.copy() if k0 > 0 else self.u_init_model.copy()
        if self.free_plan is not None:        # the boosters in no agent play the plan
            fp, free = self.free_plan, self._free_cols
            plan[:, free] = fp[np.minimum(np.arange(k0, k0 + H), fp.shape[0] - 1)][:, free]
            u_model[free] = fp[min(k0, fp.shape[0] - 1), free]
        if k0 < self.plan_until:
            u_model[:] = self.free_plan[min(k0, self.free_plan.shape[0] - 1)]
            self._k_last = k0
            u_out = u_model[self.to_scenario]
            return self.idle.step(k0, u_out, measurements, self.stats) if self.idle else u_out
        bias = self.estimator.at(k0, H)          # (n,) or, washing out after a repair, (H, n)
        if self.plan_miss is not None:
            bias = bias + plan_drift(self.plan_miss, k0, H)
        infeasible_here: list[str] = []
        soon = False                   # slack needed within the plan's first hour
        status_counts = self.stats["solver_status"]
        # at k0 = 0 the initial values stand in for the (empty) input history; the agents are
        # independent (each sees the same hold-last plan), so they solve concurrently on the
        # shared pool (same answers as one after the other; OSQP 1.1 holds the GIL, so no
        # faster on the benchmark either)
        sols = solve_concurrently(
            [lambda a=a: a.qp.solve(k0, u_past_eff, bias=bias[..., a.node_cols], u_others=plan)
             for a in self.agents], agent_pool(), plan, u_past_eff)
        for a, sol in zip(self.agents, sols):
            a.last = sol
            u_model[a.booster_cols] = sol.u_now
            self.stats["solve_ms"].append(sol.qp.solve_ms)
            self.stats["iterations"].append(sol.qp.iterations)
            self.stats["solve_ms_per_agent"][a.zone.name].append(sol.qp.solve_ms)
            status_counts[sol.qp.status] = status_counts.get(sol.qp.status, 0) + 1
            bad = sol.infeasible_nodes(SLACK_TOL)
            act_relaxed = bool(sol.active_slack.size and sol.active_slack.max() > SLACK_TOL)
            if act_relaxed:
                self.stats["active_constraint_relaxed_steps"] += 1
            nodes_bad = [a.zone.nodes[i] for i in bad]
            infeasible_here += nodes_bad
            soon = soon or needs_slack_within(sol.slack, NEAR_TERM_S / self.dt)
            rec = {"time_s": float(time_s), "agent": a.zone.name,
                   "robustly_feasible": not nodes_bad, "max_slack_mg_L": float(sol.slack.max(initial=0.0)),
                   "infeasible_nodes": ",".join(nodes_bad),
                   "first_violation_min": (float(np.argmax(sol.slack.max(axis=1) > SLACK_TOL) + 1)
                                           * self.dt / 60.0 if nodes_bad else float("nan")),
                   "active_relaxed": act_relaxed, "iterations": sol.qp.iterations,
                   "solve_ms": sol.qp.solve_ms, "status": sol.qp.status}
            if self.feasibility is not None:
                rec.update(self.feasibility.check(a.zone.name, k0, self.bias[a.node_cols]))
            self.record.append(rec)
        self._k_last = k0
        if infeasible_here:
            self.stats["infeasible_steps"] += 1
            self.stats["infeasible_steps_next_hour"] += int(soon)
            for n in infeasible_here:
                self.stats["infeasible_nodes"][n] = self.stats["infeasible_nodes"].get(n, 0) + 1
        if infeasible_here or self._inactive_changed:
            self.stats["warnings"] = self.finish_warnings()
            self._inactive_changed = False
        u_out = u_model[self.to_scenario]
        return self.idle.step(k0, u_out, measurements, self.stats) if self.idle else u_out

    def after_repair(self, k0: int, u: np.ndarray, measurements: Any = None) -> np.ndarray:
        """``u`` (scenario order, mg/L; MASS mg/min) through
        :func:`~dwqc_cli.control.trust.repair_box` (each booster between its plan and its
        constant dose for the model's memory after a detected repair), counted in
        ``repair_box_steps`` when it changed a value; a booster held because its node passes
        no water (``measurements.flow``, :class:`~dwqc_cli.control.actuators.IdleHold`) keeps
        its value. ``u`` itself, nothing computed, outside that memory."""
        if self.free_plan is None or not self.estimator.returns:
            return u
        if self._box is None:           # the plan and the constant dose, scenario order
            self._box = (self.free_plan[:, self.to_scenario], self.u_init_model[self.to_scenario])
        got = repair_box(self.estimator, k0, u, *self._box)
        if got is u:
            return u
        if self.idle is not None and k0 > 0 and measurements is not None:
            got = np.where(self.idle.idle(getattr(measurements, "flow", None)), u, got)
        self.stats["repair_box_steps"] += int(np.any(np.abs(got - u) > 1e-9))
        return got

    def held_response(self, k0: int, booster: int, value: float) -> np.ndarray:
        """The model's change of the monitored chlorine at step ``k0`` (after :meth:`observe`)
        had scenario booster ``booster`` been held at ``value`` (mg/L) since the start: (M,)
        mg/L in measurement order (the governor's evidence after a fault)."""
        col = int(self.to_scenario[booster])
        u = self.u_hist[:k0]
        est = self.estimator
        return est.change(k0, u, held_inputs(u, self.passed[:k0], col, value,
                                             self.applied[:k0], est.inflow,
                                             since=k0 - int(est.memory.max(initial=1))))

    def plan_is_stale(self) -> None:
        """A fault became known: the plan's plant run no longer describes the plant, so the
        band rows stop admitting its level (:attr:`ZoneQP.plan_band`) and the QPs decide from
        the next step on, before the window too (:attr:`plan_until`), for the rest of the run;
        the plan itself still anchors the QPs."""
        self.plan_until = 0
        self.plan_miss = None
        for ag in self.agents:
            ag.qp.plan_band = False

    def plan(self, k0: int) -> np.ndarray:
        """The agents' last plans (H, B) in model booster order from step ``k0 - 1``, the
        others at their last applied values (what a controller taking over holds first)."""
        H = self.agents[0].qp.H if self.agents else 1
        last = self.u_hist[k0 - 1] if k0 > 0 else self.u_init_model
        plan = np.tile(last, (H, 1))
        for a in self.agents:
            if a.last is not None:
                plan[:, a.booster_cols] = a.last.U
        return plan

    def _check_inactive(self, k0: int, meas: Any, applied: np.ndarray) -> None:
        q = getattr(meas, "node_quality", None)
        if q is None:
            return
        outlet = np.asarray(q)[self.booster_node_idx]
        inactive = self.setpoint & (outlet > applied + SETPOINT_PASS_TOL)
        for k in np.nonzero(inactive)[0]:
            b = self.scenario.boosters[k].node
            d = self.stats["inactive_booster_steps"]
            d[b] = d.get(b, 0) + 1
            self._inactive_changed = True

    # -- outputs ---------------------------------------------------------------------------
    def finish_warnings(self) -> list[str]:
        """Warnings about the run (infeasible steps, inactive boosters), for the CLI."""
        out = list(self.warnings)
        n = self.stats["infeasible_steps"]
        near = self.stats["infeasible_steps_next_hour"]
        # slack only far ahead in the plan is the model's uncertainty growing with the horizon
        # (kpis solver.infeasible_steps and the table's caption keep the count); a warning
        # only when the tightened band is out of reach *now* at a noticeable share of steps
        if n and near >= max(NEAR_WARN_STEPS, NEAR_WARN_SHARE * (self._k_last + 1)):
            nodes = ", ".join(f"{k} ({v} steps)" for k, v in sorted(
                self.stats["infeasible_nodes"].items(), key=lambda kv: -kv[1]))
            out.append(f"rfmpc: {n} of {self._k_last + 1} control steps were not robustly feasible "
                       f"(tightened band needed slack) at node(s) {nodes}; {near} of them within "
                       "the plan's first hour; see feasibility_record.parquet")
        ina = self.stats["inactive_booster_steps"]
        if ina:
            out.append("rfmpc: SETPOINT booster(s) inactive (inflow above setpoint) for "
                       + ", ".join(f"{b}: {v} steps" for b, v in ina.items()))
        return out

    def outputs(self) -> ControllerOutputs:
        """feasibility_record.parquet (per step and agent), feasibility.json (offline boxes)."""
        import pandas as pd

        tables = {}
        if self.record:
            tables["feasibility_record.parquet"] = (pd.DataFrame(self.record), {"units": {
                "time_s": "s", "max_slack_mg_L": "mg/L", "first_violation_min": "min",
                "solve_ms": "ms"}})
        doc = {"agents": self.stats["agents"], "safety_zone_mg_L": self.safety_zone,
               "slack_tolerance_mg_L": SLACK_TOL,
               "infeasible_steps": self.stats["infeasible_steps"],
               "infeasible_nodes": self.stats["infeasible_nodes"]}
        if self.feasibility is not None:
            doc["sets"] = self.feasibility.to_json()
        self.stats["warnings"] = self.finish_warnings()
        return ControllerOutputs(tables=tables, documents={"feasibility.json": doc},
                                 warnings=list(self.stats["warnings"]))


def _use_plan(ctrl: RFMPC, plan) -> None:
    """The plan's drift (:func:`~dwqc_cli.control.trust.plan_drift`) and, while the
    look-ahead ends before the evaluation window, the plan played (no step the QPs weigh is
    judged and the plan was chosen, on the plant, for the window)."""
    ctrl.plan_miss = plan_miss(ctrl.scenario, ctrl.model, plan, ctrl.to_scenario)
    if ctrl.agents:
        first = window_steps(ctrl.scenario, ctrl.dt, ctrl.model.n_steps)
        ctrl.plan_until = max(0, int(first[0]) - ctrl.agents[0].qp.H) if first.size else 0
        ctrl.stats["plan_played_steps"] = ctrl.plan_until


def build_rfmpc(scenario: Scenario, network, inputs: ControllerInputs) -> RFMPC:
    """``controller.type: rfmpc``, modes centralized / decentralized, on the normal state's
    model and partition (``inputs``)."""
    c: RFMPCSettings = scenario.controller
    models = inputs.models
    if not models:
        raise ScenarioError("the rfmpc controller needs identified models", field="controller.type",
                            fix="let the pipeline identify them (dwqc simulate / dwqc identify)")
    state = "normal" if "normal" in models else next(iter(models))
    model = models[state]
    dt = float(scenario.time.control_step)
    if abs(model.control_step_s - dt) > 1e-6:
        raise ScenarioError(f"model control step {model.control_step_s:g} s differs from the "
                            f"scenario's {dt:g} s", field="time.control_step")
    missing = [b for b in scenario.booster_ids if b not in model.boosters]
    if missing:
        raise ScenarioError(f"booster(s) {', '.join(missing)} have no identified model",
                            field="boosters", fix="re-run dwqc identify")
    normal = inputs.normal
    if normal is None:
        raise ScenarioError("the partition found no operational state to control",
                            field="boosters", fix="check the network's hydraulics (dwqc partition)")
    controls = {b: [n for n in v if n in model.nodes] for b, v in normal.controls.items()
                if b in model.boosters}
    bids = scenario.booster_ids
    controls, pinned, pin_warns = pin_blind(scenario, model, controls, inputs.plan)
    if c.mode == "centralized":
        nodes = list(dict.fromkeys(n for b in bids for n in controls.get(b, [])))
        nodes = [n for n in scenario.monitored_ids if n in nodes]
        # a booster that controls no node and whose identified gain reaches none of them only
        # costs the QP time: it holds its initial value, as in the decentralized mode
        live = tuple(b for b in bids if b not in pinned
                     and (controls.get(b) or reach_of(model, (b,)) & set(nodes)))
        zones = [Zone("central", live, tuple(nodes))] if nodes else []
    else:
        zones = agents_of(controls, bids, c.agents)
    warns: list[str] = list(inputs.warnings) + pin_warns
    mon = scenario.monitored_ids
    eps_by_node = dict(inputs.safety_zone)
    agents = []
    cost = None
    if c.objective == "economic":
        from dwqc_cli.control.economic import state_costs
        cost = state_costs(scenario, network, inputs.predicted, model.n_steps,
                           int(round(c.prediction_horizon / dt)), c.weights.chlorine)[frozenset()]
    for z in zones:
        qp = ZoneQP(model, z, zone_settings(scenario, c, z, eps_by_node, cost, inputs.plan))
        agents.append(Agent(zone=z, qp=qp,
                            booster_cols=np.array([model.boosters.index(b) for b in z.boosters]),
                            node_cols=np.array([model.nodes.index(n) for n in z.nodes])))
    u0_m = np.zeros(model.n_inputs)
    to_scen = np.array([model.boosters.index(b) for b in bids], dtype=np.int64)
    u0_m[to_scen] = initial_values(scenario, network)
    # (nodes no booster controls are named with the reason by the pipeline's serviceability)
    uncontrolled = [n for n in mon if not any(n in z.nodes for z in zones)]
    free_plan = None
    if inputs.plan is not None and c.objective != "economic":
        # a booster in no agent gets no feedback: it plays the plan shown on the plant (the
        # agents' plan assumes its values there; held at its initial value instead, its water
        # reaches the nodes through tanks, beyond the model's memory: Net3's booster 60)
        free_plan = inputs.plan.in_model_order(model.n_inputs, to_scen)
    ctrl = RFMPC(scenario=scenario, model=model, agents=agents, settings=c, dt=dt,
                 u_init_model=u0_m, to_scenario=to_scen, free_plan=free_plan,
                 booster_node_idx=np.array([network.node_index(b) for b in bids], dtype=np.int64),
                 setpoint=np.array([b.type == "SETPOINT" for b in scenario.boosters]),
                 safety_zone=eps_by_node, warnings=warns)
    ctrl.stats["pinned_boosters"] = pinned
    if free_plan is not None:
        _use_plan(ctrl, inputs.plan)
    if c.feasibility_every > 0 and agents:
        from dwqc_cli.control.feasibility import FeasibilitySets
        cdir = inputs.cache_dir / "feasibility" if inputs.cache_dir is not None else None
        ctrl.feasibility = FeasibilitySets.compute(
            scenario, models, zones, {a.zone.name: a.qp.bstart for a in agents},
            initial_values(scenario, network), eps_by_node, c, cache_dir=cdir)
    ctrl.idle = IdleHold.of(network, bids)
    ctrl.stats["uncontrolled_nodes"] = uncontrolled
    ctrl.stats["state"] = state
    return ctrl
