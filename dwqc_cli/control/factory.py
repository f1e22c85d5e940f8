"""The controller factory: the scenario's controller built from the stages' typed outputs
(:class:`~dwqc_cli.control.inputs.ControllerInputs`). The distributed controller's set-up
(agents, their controllers per operational state, fault detection, supervision) is here too."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dwqc_cli.config.models import BUILTIN_CONTROLLERS, RFMPCSettings, Scenario
from dwqc_cli.control.base import Controller
from dwqc_cli.planning.values import initial_values
from dwqc_cli.control.agents import QPFactory, agent_groups, agent_name, state_set
from dwqc_cli.control.cooperation import COOP_REACH
from dwqc_cli.control.dssrfmpc import DSSRFMPC
from dwqc_cli.control.supervisor import OracleDetector, Supervisor, residual_detector
from dwqc_cli.control.inputs import ControllerInputs
from dwqc_cli.control.registry import controller_type
from dwqc_cli.control.safety import resolve_safety_zone
from dwqc_cli.control.trust import blind_nodes, pin_blind, plan_miss
from dwqc_cli.errors import ScenarioError


def build_controller(scenario: Scenario, network, inputs: ControllerInputs | None = None
                     ) -> Controller:
    """The controller a scenario asks for, built by its type's registration
    (:mod:`dwqc_cli.control.registry`) from the stages' outputs ``inputs`` (models, partition,
    predicted hydraulics, resolved safety zone; :func:`dwqc_cli.control.needs` says which a
    type reads). Inputs without a safety zone get it resolved here
    (:func:`~dwqc_cli.control.safety.resolve_safety_zone`). A type registered from outside the
    package is guarded (:class:`~dwqc_cli.control.external.Guarded`)."""
    inputs = inputs or ControllerInputs()
    if not inputs.safety_zone:
        sz, warns = resolve_safety_zone(scenario, inputs.models, network)
        inputs = replace(inputs, safety_zone=sz, warnings=tuple(inputs.warnings) + tuple(warns))
    spec = controller_type(scenario)
    built = spec.build(scenario, network, inputs)
    if spec.settings in BUILTIN_CONTROLLERS:
        return built
    from dwqc_cli.control.external import Guarded    # a registered type: bounds and bad
    return Guarded.of(built, scenario, network, label=spec.label)   # answers guarded


def _flowing(network, bids, predicted) -> dict:
    """{fault set: {booster: share of the state's predicted time its node passes water}}."""
    if network is None or not predicted:
        return {}
    from dwqc_cli.control.actuators import IdleHold
    idle = IdleHold.of(network, list(bids))
    return {k: dict(zip(bids, idle.flowing_share(rec.flow))) for k, rec in predicted.items()}


def _pinned(scenario: Scenario, model, normal, infos: list, groups: list, plan,
            boosters: tuple, how: str) -> tuple:
    """:func:`~dwqc_cli.control.trust.pin_blind` for the distributed controller: (the normal
    state's info and the states' infos without the blind nodes, the agent groups of the other
    boosters, {pinned booster: blind nodes}, warnings, the plan (K, B) in model order or None
    when nothing is pinned). The agents are fixed over the run, so a pinned booster is in none
    in the fault states either: there it holds its last value (the emergency strategy
    ``hold``'s rule), where the centralized and decentralized modes' fault-state controllers
    move it."""
    ctl = {b: [n for n in v if n in model.nodes] for b, v in normal.controls.items()}
    _, pinned, warns = pin_blind(scenario, model, ctl, plan)
    blind = set(blind_nodes(scenario, model))
    if blind:
        clean = replace(normal, controls={b: [n for n in v if n not in blind]
                                          for b, v in normal.controls.items()})
        infos = [clean if s is normal else s for s in infos]
        normal = clean
    if not pinned:
        return normal, infos, groups, {}, warns, None
    groups = agent_groups(infos, [b for b in scenario.booster_ids if b not in pinned], how)
    cols = np.array([boosters.index(b) for b in scenario.booster_ids], dtype=np.int64)
    return normal, infos, groups, pinned, warns, plan.in_model_order(len(boosters), cols)


def _detector(scenario: Scenario, network, inputs: ControllerInputs):
    """The fault management unit of ``controller.fault_detection``: the residual detector on
    the predicted hydraulics, or the oracle."""
    fd = scenario.controller.fault_detection
    if fd.mode == "residual":
        if inputs.predicted is None:
            raise ScenarioError("the residual fault detector needs the predicted hydraulics",
                                field="controller.fault_detection.mode",
                                fix="run through the pipeline (it predicts them)")
        return residual_detector(scenario, network, inputs.predicted)
    return OracleDetector(scenario.faults, float(scenario.time.control_step), fd.delay_steps)


def build_dssrfmpc(scenario: Scenario, network, inputs: ControllerInputs, *,
                   coop_reach: float | None = COOP_REACH, groups: list | None = None,
                   pin: bool = False) -> DSSRFMPC:
    """``controller: {type: rfmpc, mode: distributed}`` from the models and the partition of
    every operational state (``inputs``); ``inputs.predicted`` feeds the residual detector.
    ``groups`` (tuples of boosters) replaces the agents of ``controller.agents`` (the fault
    states of the centralized mode: one agent, :mod:`dwqc_cli.control.faultswitch`);
    ``coop_reach`` None: every agent's QP over its own nodes only (the decentralized mode's).
    ``pin`` (the controller of the fault-free state too, with a plan): the nodes the normal
    model cannot judge leave its QPs and the boosters whose water reaches them are in no
    agent, playing the plan while no fault is known (:func:`~dwqc_cli.control.trust.pin_blind`,
    as :func:`~dwqc_cli.control.rfmpc.build_rfmpc` does)."""
    c: RFMPCSettings = scenario.controller
    models = inputs.models
    infos = [s for s in inputs.states if s.name in models]
    if not infos:
        raise ScenarioError("no operational state has both a model and a partition",
                            field="faults", fix="check dwqc partition and dwqc identify")
    normal = next((s for s in infos if not s.faults), infos[0])
    boosters = tuple(models[normal.name].boosters)
    for s in infos:
        if tuple(models[s.name].boosters) != boosters:
            raise ScenarioError(f"state {s.name}: model boosters differ from the normal state's")
    bids = scenario.booster_ids
    missing = [b for b in bids if b not in boosters]
    if missing:
        raise ScenarioError(f"booster(s) {', '.join(missing)} have no identified model",
                            field="boosters", fix="re-run dwqc identify")
    groups = groups or agent_groups(infos, list(bids), c.agents)
    pinned, pin_warns, free_plan = {}, [], None
    if pin and inputs.plan is not None and c.objective != "economic":
        normal, infos, groups, pinned, pin_warns, free_plan = _pinned(
            scenario, models[normal.name], normal, infos, groups, inputs.plan, boosters, c.agents)
    costs = None
    if c.objective == "economic":
        from dwqc_cli.control.economic import state_costs
        dt = float(scenario.time.control_step)
        costs = state_costs(scenario, network, inputs.predicted, models[normal.name].n_steps,
                            int(round(c.prediction_horizon / dt)), c.weights.chlorine)
    factory = QPFactory(scenario, c, dict(inputs.safety_zone), costs, plan=inputs.plan)
    flowing = _flowing(network, bids, inputs.predicted)
    sets = {s.faults: state_set(s, models[s.name], normal, groups, factory, coop_reach,
                                flowing.get(s.faults)) for s in infos}
    detector = _detector(scenario, network, inputs)
    agents = [agent_name(g) for g in groups]

    def zone_states(faults: frozenset) -> dict:
        best = faults if faults in sets else max((k for k in sets if k <= faults), key=len,
                                                 default=frozenset())
        return dict(sets[best].agent_state)

    sw = c.switching
    sup = Supervisor(zones=agents, zone_states=zone_states, detector=detector, steps=sw.steps,
                     hold_steps=sw.hold_steps, mode=sw.mode)
    dt = float(scenario.time.control_step)
    u0_m = np.zeros(len(boosters))
    to_scen = np.array([boosters.index(b) for b in bids], dtype=np.int64)
    u0_m[to_scen] = initial_values(scenario, network)
    ctrl = DSSRFMPC(scenario=scenario, settings=c, sets=sets, agents=agents,
                    agent_boosters={agent_name(g): g for g in groups}, boosters=boosters, dt=dt,
                    H=int(round(c.prediction_horizon / dt)), u_init_model=u0_m,
                    to_scenario=to_scen, monitored=list(scenario.monitored_ids), supervisor=sup,
                    qp_factory=factory, safety_zone=dict(inputs.safety_zone),
                    price_active=bool(c.cooperation.prices),
                    warnings=list(inputs.warnings) + pin_warns, free_plan=free_plan,
                    setpoint=np.array([b.type == "SETPOINT" for b in scenario.boosters]),
                    booster_node_idx=(np.array([network.node_index(b) for b in bids],
                                               dtype=np.int64) if network is not None else None))
    if network is not None:
        from dwqc_cli.control.actuators import IdleHold
        ctrl.idle = IdleHold.of(network, bids)
    ctrl.stats["uncontrolled_nodes"] = {st.info.name: st.info.uncontrolled for st in sets.values()}
    ctrl.stats["pinned_boosters"] = pinned
    if inputs.plan is not None and c.objective != "economic" and frozenset() in sets:
        ctrl.plan_miss = plan_miss(scenario, sets[frozenset()].model, inputs.plan, to_scen)
        if pin:                 # its own fault-free state: the box after a repair as well
            ctrl.plan_u = np.asarray(inputs.plan.u, dtype=float)
    return ctrl
