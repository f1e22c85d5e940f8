"""Robustly feasible MPC in closed loop (``controller.type: rfmpc``; thesis ch. 4, 6.3).

``mode: centralized`` — one QP over every booster and every controlled monitored node.
``mode: decentralized`` — one independent QP per agent (a region of boosters that share
controlled nodes, or one booster's zone, see ``agents``); an agent assumes the other agents'
boosters hold their last applied values (no exchange). ``distributed`` is issue 6.

Each control step k0 (t = k0 * dt):

1. the input applied over the last step (``measurements.injection``) is appended to the
   history, and the model's one-step prediction of y(k0) from that history is compared with the
   measured chlorine: bias d = d + g (y_meas - y_hat - d) per node (NaN readings keep d);
2. every agent's QP (:class:`~dwqc_cli.control.zoneqp.ZoneQP`) is updated with the step's
   time-varying model terms, the free response + d, the other boosters' planned inputs, and
   solved warm-started from its shifted previous solution;
3. the first move of each agent is applied; boosters in no agent hold their initial value.

A step whose QP needs slack on the tightened band (beyond ``SLACK_TOL``) is *infeasible*: the
current initial output lies outside the robustly feasible set of that agent's controller; the
step, the nodes and the size of the slack are recorded. SETPOINT boosters found inactive
(measured outlet above the setpoint, i.e. the inflow exceeded it) are counted too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dwqc_cli.config.models import RFMPCController, Scenario
from dwqc_cli.control.base import initial_values, register
from dwqc_cli.control.distributed import agent_pool, solve_concurrently
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSettings, ZoneSolution, _TermBlock
from dwqc_cli.errors import NotBuiltError, ScenarioError
from dwqc_cli.identify.model import StateModel

SLACK_TOL = 5e-4          # mg/L of band slack counted as infeasibility (solver tolerance ~1e-4)
INACTIVE_TOL = 1e-3       # mg/L: SETPOINT outlet above setpoint by more than this = inactive


# --------------------------------------------------------------------------- context

def resolve_models(scenario: Scenario, network, context: dict) -> dict[str, StateModel]:
    """{state: StateModel}: ``context['models']`` if given, else the identification stage's
    ``api.models_for`` (cached on disk)."""
    models = context.get("models")
    if models:
        return dict(models)
    loaded = context.get("loaded")
    try:
        from dwqc_cli.api import models_for
    except ImportError:  # pragma: no cover - identification stage missing
        models_for = None
    if models_for is None or loaded is None:
        raise NotBuiltError("the rfmpc controller needs identified models (dwqc identify)",
                            field="controller.type", fix="run with a loaded scenario so models_for() can identify them")
    return dict(models_for(loaded, network))


def controls_from_partition(scenario: Scenario, network, context: dict,
                            model: StateModel) -> dict[str, list[str]]:
    """booster -> controlled monitored nodes of the normal state: ``context['controls']`` if
    given, else the partition stage's analysis, else the model's gains (node -> boosters whose
    mean gain is at least half the node's largest)."""
    if context.get("controls"):
        return {b: list(v) for b, v in context["controls"].items()}
    try:
        from dwqc_cli.partition.cache import cached_partition as partition
        res = partition(context.get("loaded") or scenario, network)
        return {b: list(v) for b, v in res.states[0].controls.items()}
    except (ImportError, ScenarioError, KeyError, IndexError):
        pass
    B, N = model.n_inputs, model.n_outputs
    g = np.zeros((N, B))
    np.add.at(g, (model.terms.row, model.terms.b), model.terms.nominal)
    g /= max(model.n_steps, 1)
    out: dict[str, list[str]] = {b: [] for b in model.boosters}
    for n in range(N):
        if g[n].max() <= 0:
            continue
        for b in np.nonzero(g[n] >= 0.5 * g[n].max())[0]:
            out[model.boosters[b]].append(model.nodes[n])
    return out


def booster_groups(controls_per_state: "list[dict[str, list[str]]]", live: list[str]
                   ) -> list[tuple[str, ...]]:
    """Connected groups of the ``live`` boosters that share a controlled node in any of the
    given booster -> nodes maps (union-find), in booster order."""
    parent = {b: b for b in live}

    def find(a: str) -> str:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for controls in controls_per_state:
        owner: dict[str, str] = {}
        for b in live:
            for n in controls.get(b, []):
                if n in owner:
                    parent[find(b)] = find(owner[n])
                else:
                    owner[n] = b
    groups: dict[str, list[str]] = {}
    for b in live:
        groups.setdefault(find(b), []).append(b)
    return [tuple(g) for g in groups.values()]


def agents_of(controls: dict[str, list[str]], boosters: list[str], how: str) -> list[Zone]:
    """Agents from booster -> nodes: 'zone' = one per booster that controls something;
    'region' = connected groups of boosters sharing controlled nodes."""
    live = [b for b in boosters if controls.get(b)]
    if how == "zone":
        return [Zone(f"zone_{b}", (b,), tuple(controls[b])) for b in live]
    zones = []
    for bs in booster_groups([controls], live):
        nodes = list(dict.fromkeys(n for b in bs for n in controls[b]))
        zones.append(Zone("region_" + "_".join(bs), tuple(bs), tuple(nodes)))
    return zones


def auto_safety_zone(model: StateModel, nodes: list[int], u_nominal: np.ndarray,
                     band_width: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """``safety_zone: auto``: per node, the largest half-width of the model's output interval
    (parameter and free-response boxes) at the nominal inputs over the run — if the nominal
    prediction stays inside the band tightened by this much, every model in the box stays in
    the band. Capped at 40% of the band width (with a warning)."""
    u = np.tile(u_nominal, (model.n_steps, 1))
    lo = model.simulate(u, "lo")[:, nodes]
    hi = model.simulate(u, "hi")[:, nodes]
    eps = np.max(np.abs(hi - lo), axis=0) / 2.0
    warns = []
    cap = 0.4 * band_width
    for i, n in enumerate(nodes):
        if eps[i] > cap[i]:
            warns.append(f"safety_zone auto: node {model.nodes[n]} model uncertainty "
                         f"{eps[i]:.3f} mg/L exceeds 40% of its band; capped at {cap[i]:.3f}")
    return np.minimum(eps, cap), warns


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
    settings: RFMPCController
    dt: float
    u_init_model: np.ndarray            # (B,) initial values in model booster order
    to_scenario: np.ndarray             # scenario booster k -> model booster index
    monitored_cols: np.ndarray          # scenario monitored m -> model node index (-1 none)
    booster_node_idx: np.ndarray        # scenario booster k -> network node index
    setpoint: np.ndarray                # scenario booster k is SETPOINT
    safety_zone: dict[str, float]
    feasibility: Any = None             # FeasibilitySets or None
    drives_boosters: bool = True
    warnings: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        B = self.model.n_inputs
        self.u_hist = np.zeros((self.model.n_steps, B))
        self.bias = np.zeros(self.model.n_outputs)
        self._all = _TermBlock(self.model.terms, np.arange(self.model.n_outputs),
                               np.zeros(0, dtype=np.int64), B, 1, np.zeros(1, dtype=np.int64), 1)
        self.stats: dict = {"solve_ms": [], "iterations": [], "infeasible_steps": 0,
                            "mode": self.settings.mode,
                            "agents": {a.zone.name: {"boosters": list(a.zone.boosters),
                                                     "nodes": list(a.zone.nodes)} for a in self.agents},
                            "horizon_steps": self.agents[0].qp.H if self.agents else 0,
                            "move_blocking": self.settings.move_blocking,
                            "solve_ms_per_agent": {a.zone.name: [] for a in self.agents},
                            "inactive_booster_steps": {}, "active_constraint_relaxed_steps": 0,
                            "infeasible_nodes": {}, "solver_status": {},
                            "safety_zone_mg_L": self.safety_zone}
        self.record: list[dict] = []
        self._k_last = -1
        self._inactive_changed = False
        self.stats["warnings"] = list(self.warnings)

    # -- helpers ---------------------------------------------------------------------------
    def _predicted_now(self, k0: int) -> np.ndarray:
        f = self.model.free[min(k0, self.model.n_steps - 1)]
        return f + self._all.one_step(k0, self.u_hist[:k0])

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        k0 = int(round(time_s / self.dt))
        model = self.model
        if k0 >= model.n_steps - 1:
            raise ScenarioError(f"the model covers {model.n_steps} control steps; the run asks for "
                                f"step {k0}", fix="identify with the scenario's duration + horizon")
        if k0 > 0:
            applied = np.asarray(measurements.injection, dtype=float)
            u = self.u_hist[k0 - 1]
            u[self.to_scenario] = applied
            self._check_inactive(k0, measurements, applied)
        # output feedback: bias of the model's one-step prediction
        y_hat = self._predicted_now(k0)
        y = np.asarray(measurements.chlorine, dtype=float)
        d_new = self.bias.copy()
        ok = (self.monitored_cols >= 0) & np.isfinite(y)
        cols = self.monitored_cols[ok]
        d_new[cols] = y[ok] - y_hat[cols]
        g = self.settings.feedback_gain
        self.bias = self.bias + g * (d_new - self.bias)
        # hold-last plan for everyone, then each agent solves
        u_past = self.u_hist[:k0]
        last = u_past[-1] if k0 > 0 else self.u_init_model
        u_past_eff = u_past if k0 > 0 else self.u_init_model[None, :]
        H = self.agents[0].qp.H if self.agents else 1
        plan = np.tile(last, (H, 1))
        u_model = last.copy() if k0 > 0 else self.u_init_model.copy()
        infeasible_here: list[str] = []
        status_counts = self.stats["solver_status"]
        # at k0 = 0 the initial values stand in for the (empty) input history; the agents are
        # independent (each sees the same hold-last plan), so they solve concurrently on the
        # shared pool (same answers as one after the other; OSQP 1.1 holds the GIL, so no
        # faster on the benchmark either)
        sols = solve_concurrently(
            [lambda a=a: a.qp.solve(k0, u_past_eff, bias=self.bias[a.node_cols], u_others=plan)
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
            for n in infeasible_here:
                self.stats["infeasible_nodes"][n] = self.stats["infeasible_nodes"].get(n, 0) + 1
        if infeasible_here or self._inactive_changed:
            self.stats["warnings"] = self.finish_warnings()
            self._inactive_changed = False
        return u_model[self.to_scenario]

    def _check_inactive(self, k0: int, meas: Any, applied: np.ndarray) -> None:
        q = getattr(meas, "node_quality", None)
        if q is None:
            return
        outlet = np.asarray(q)[self.booster_node_idx]
        inactive = self.setpoint & (outlet > applied + INACTIVE_TOL)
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
        if n:
            nodes = ", ".join(f"{k} ({v} steps)" for k, v in sorted(
                self.stats["infeasible_nodes"].items(), key=lambda kv: -kv[1]))
            out.append(f"rfmpc: {n} of {self._k_last + 1} control steps were not robustly feasible "
                       f"(tightened band needed slack) at node(s) {nodes}; see feasibility_record.parquet")
        ina = self.stats["inactive_booster_steps"]
        if ina:
            out.append("rfmpc: SETPOINT booster(s) inactive (inflow above setpoint) for "
                       + ", ".join(f"{b}: {v} steps" for b, v in ina.items()))
        return out

    @property
    def all_warnings(self) -> list[str]:
        return self.finish_warnings()

    def artifacts(self, rd) -> None:
        """feasibility_record.parquet (per step and agent) and feasibility.json (offline boxes)."""
        import json

        import pandas as pd

        from dwqc_cli.results.tables import parquet_bytes
        if self.record:
            df = pd.DataFrame(self.record)
            rd.write_bytes("feasibility_record.parquet", parquet_bytes(df, {"units": {
                "time_s": "s", "max_slack_mg_L": "mg/L", "first_violation_min": "min",
                "solve_ms": "ms"}}))
        doc = {"agents": self.stats["agents"], "safety_zone_mg_L": self.safety_zone,
               "slack_tolerance_mg_L": SLACK_TOL,
               "infeasible_steps": self.stats["infeasible_steps"],
               "infeasible_nodes": self.stats["infeasible_nodes"]}
        if self.feasibility is not None:
            doc["sets"] = self.feasibility.to_json()
        rd.write_text("feasibility.json", json.dumps(doc, indent=1) + "\n")
        self.stats["warnings"] = self.finish_warnings()


def zone_settings(scenario: Scenario, c: RFMPCController, model: StateModel, zone: Zone,
                  eps_by_node: dict[str, float]) -> ZoneSettings:
    dt = float(scenario.time.control_step)
    bmap = {b.node: b for b in scenario.boosters}
    lo = np.array([scenario.band_of(n).low for n in zone.nodes])
    hi = np.array([scenario.band_of(n).high for n in zone.nodes])
    ref = np.full(len(zone.nodes), np.nan) if c.reference is None else np.full(len(zone.nodes), c.reference)
    ref = np.where(np.isnan(ref), (lo + hi) / 2, ref)
    w = np.array([c.weights.tracking * c.weights.nodes.get(n, 1.0) for n in zone.nodes])
    tol = c.solver_tolerance
    return ZoneSettings(
        horizon=int(round(c.prediction_horizon / dt)),
        control_horizon=int(round(c.control_horizon / dt)),
        move_blocking=c.move_blocking,
        head_blocking=c.head_blocking,
        head_steps=int(round(c.head_span / dt)),
        u_min=np.array([bmap[b].u_min for b in zone.boosters]),
        u_max=np.array([bmap[b].u_max for b in zone.boosters]),
        band_lo=lo, band_hi=hi, safety_zone=np.array([eps_by_node[n] for n in zone.nodes]),
        reference=ref, node_weights=w, du_weight=c.weights.du, slack_penalty=c.slack_penalty,
        u_weight=c.weights.u,
        u_nominal=np.array([bmap[b].initial if bmap[b].initial is not None
                            else min(max(0.3, bmap[b].u_min), bmap[b].u_max) for b in zone.boosters]),
        active_margin=c.active_margin, slack_blocking=c.slack_blocking,
        band_full=int(round(c.band_full / dt)), band_every=max(1, int(round(c.band_every / dt))),
        # no Ruiz scaling: it is redone on every matrix update and did not pay (fewer
        # iterations without it on the benchmark zones)
        solver={"eps_abs": tol, "eps_rel": 10 * tol, "scaling": 0}, prune=1e-3)


@register("rfmpc")
def build_rfmpc(scenario: Scenario, network, **context: Any) -> RFMPC:
    """Factory for ``controller.type: rfmpc``. Context keys: ``models`` ({state: StateModel}),
    ``controls`` (booster -> nodes), ``loaded`` (for the identification/partition stages)."""
    c: RFMPCController = scenario.controller
    if c.mode == "distributed":
        raise NotBuiltError("rfmpc mode 'distributed' (cooperative agents) is not built yet",
                            field="controller.mode", fix="use 'centralized' or 'decentralized'")
    models = resolve_models(scenario, network, context)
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
    controls = controls_from_partition(scenario, network, context, model)
    controls = {b: [n for n in v if n in model.nodes] for b, v in controls.items()
                if b in model.boosters}
    bids = scenario.booster_ids
    if c.mode == "centralized":
        nodes = list(dict.fromkeys(n for b in bids for n in controls.get(b, [])))
        nodes = [n for n in scenario.monitored_ids if n in nodes]
        zones = [Zone("central", tuple(bids), tuple(nodes))] if nodes else []
    else:
        zones = agents_of(controls, bids, c.agents)
    warns: list[str] = []
    mon = scenario.monitored_ids
    if isinstance(c.safety_zone, str):
        nodes_idx = [model.nodes.index(n) for n in mon if n in model.nodes]
        width = np.array([scenario.band_of(model.nodes[i]).high - scenario.band_of(model.nodes[i]).low
                          for i in nodes_idx])
        u_nom = initial_values(scenario, network)
        u_nom_m = np.zeros(model.n_inputs)
        u_nom_m[[model.boosters.index(b) for b in bids]] = u_nom
        eps, w = auto_safety_zone(model, nodes_idx, u_nom_m, width)
        warns += w
        eps_by_node = {model.nodes[i]: float(e) for i, e in zip(nodes_idx, eps)}
    else:
        eps_by_node = {n: float(c.safety_zone) for n in mon}
    agents = []
    for z in zones:
        zs = zone_settings(scenario, c, model, z, eps_by_node)
        qp = ZoneQP(model, z, zs)
        agents.append(Agent(zone=z, qp=qp,
                            booster_cols=np.array([model.boosters.index(b) for b in z.boosters]),
                            node_cols=np.array([model.nodes.index(n) for n in z.nodes])))
    u0 = initial_values(scenario, network)
    u0_m = np.zeros(model.n_inputs)
    to_scen = np.array([model.boosters.index(b) for b in bids], dtype=np.int64)
    u0_m[to_scen] = u0
    uncontrolled = [n for n in mon if not any(n in z.nodes for z in zones)]
    if uncontrolled:
        warns.append(f"rfmpc: monitored node(s) {', '.join(uncontrolled)} are controlled by no "
                     "booster (partition) and left out of the QPs")
    ctrl = RFMPC(scenario=scenario, model=model, agents=agents, settings=c, dt=dt,
                 u_init_model=u0_m, to_scenario=to_scen,
                 monitored_cols=np.array([model.nodes.index(n) if n in model.nodes else -1
                                          for n in mon], dtype=np.int64),
                 booster_node_idx=np.array([network.node_index(b) for b in bids], dtype=np.int64),
                 setpoint=np.array([b.type == "SETPOINT" for b in scenario.boosters]),
                 safety_zone=eps_by_node, warnings=warns)
    if c.feasibility_every > 0 and agents:
        from dwqc_cli.control.feasibility import FeasibilitySets
        loaded = context.get("loaded")
        cdir = (Path(loaded.path).resolve().parent / ".dwqc-cache" / "feasibility"
                if loaded is not None and getattr(loaded, "path", None) else None)
        ctrl.feasibility = FeasibilitySets.compute(scenario, models, zones, ctrl, c, cache_dir=cdir)
    ctrl.stats["uncontrolled_nodes"] = uncontrolled
    ctrl.stats["state"] = state
    return ctrl
