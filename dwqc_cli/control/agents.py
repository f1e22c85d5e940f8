"""The agents of the distributed controller and their controllers per operational state.

Agents are fixed over the run: one per booster that controls something in some state
(``agents: zone``), or one per region, the connected groups of boosters sharing a controlled
node in *any* state (``agents: region``). Per operational state (:class:`StateSet`) every agent
gets its state (normal / disturbed / emergency, from the partition's zone states), the nodes
it controls, the nodes of its normal zone nobody controls now, and a zone QP on that state's
model over every controlled node its boosters reach (its share of the global objective).
Agents are named by their boosters joined with '+', e.g. ``5+8`` (:func:`agent_name`), in every
controller and output.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dwqc_cli.config.models import RFMPCSettings, Scenario
from dwqc_cli.control.cooperation import inflow_reach, reach_of
from dwqc_cli.control.inputs import StateInfo
from dwqc_cli.control.prediction import PredictionTerms
from dwqc_cli.control.zoneqp import Zone, ZoneQP, zone_settings

RANK = {"normal": 0, "disturbed": 1, "emergency": 2}


def agent_name(boosters) -> str:
    """The one naming scheme of agents: their boosters joined by '+' (``5+8``)."""
    return "+".join(boosters)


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
    qps: dict                 # agent -> ZoneQP | None (idle, or emergency with nothing to serve)
    agent_state: dict         # agent -> normal | disturbed | emergency
    own_nodes: dict           # agent -> nodes it controls
    unserved: dict            # agent -> nodes of its normal zone nobody controls now
    central: ZoneQP | None = None       # centralised comparator, solved to 1e-6
    central_tol: ZoneQP | None = None   # the same at the agents' solver tolerance
    # agent -> (PredictionTerms of the downstream SETPOINT boosters' inflow on its moves,
    # their model indices), for cooperation.prices
    prices: dict = field(default_factory=dict)
    # agent -> agents whose chlorine reaches its SETPOINT boosters' inflow (sweep order)
    upstream: dict = field(default_factory=dict)
    # agent -> (ZoneQP over its boosters and the downstream ones it feeds, its own local
    # columns, the downstream agents), for cooperation.coupled_inputs
    coupled: dict = field(default_factory=dict)
    # agent -> (its boosters,) bool: the booster's water still reaches a node of its normal
    # zone in this state (the partition's impact): held, not switched off, in emergency
    reaches: dict = field(default_factory=dict)


class QPFactory:
    """Zone QPs of one scenario: settings from the controller, the resolved safety zone."""

    def __init__(self, scenario: Scenario, settings: RFMPCSettings, safety_zone: dict,
                 chlorine_costs: dict | None = None, plan=None):
        self.scenario, self.settings, self.eps = scenario, settings, safety_zone
        self.costs = chlorine_costs     # economic objective: {frozenset(faults): cost}
        self.plan = plan                # feedforward plan (control.inputs.Plan) or None

    def make(self, st: StateSet, name: str, boosters: tuple, nodes: tuple,
             accurate: bool = False) -> ZoneQP:
        z = Zone(name, boosters, nodes)
        cost = (self.costs.get(st.info.faults, self.costs[frozenset()])
                if self.costs is not None else None)
        # a fault state's QPs keep the plan's inputs as their anchor (the plan was judged
        # under the declared faults) with the band's reference (its response is the
        # fault-free flows'): zone_settings(faulted=True)
        zs = zone_settings(self.scenario, self.settings, z, self.eps, cost, self.plan,
                           faulted=bool(st.info.faults))
        if accurate:
            # the centralised comparator is a yardstick: solved to 1e-6, far below the agents'
            # tolerance, so that cost ratios measure cooperation, not OSQP's stopping point
            zs = dataclasses.replace(zs, solver={**zs.solver, "eps_abs": 1e-6, "eps_rel": 1e-6,
                                                 "max_iter": 50000})
        return ZoneQP(st.model, z, zs, name=f"{st.info.name}:{name}")

    def central(self, st: StateSet, groups, name: str, accurate: bool = True) -> ZoneQP | None:
        """The centralised QP of a state (every live booster, every controlled node)."""
        live = tuple(b for g in groups for b in g)
        nodes = tuple(n for n in self.scenario.monitored_ids
                      if any(n in st.info.controls.get(b, []) for b in live))
        return self.make(st, name, live, nodes, accurate=accurate) if nodes else None


CUT_SHARE = 0.5     # a booster passing water less than this share of a state's time: path cut


def state_set(s: StateInfo, model, normal: StateInfo, groups, factory: QPFactory,
              coop_reach: float | None, flowing: dict | None = None) -> StateSet:
    """The agents' controllers of one operational state (see the module docstring);
    ``coop_reach`` None: each agent's QP covers only the nodes it controls. ``flowing``
    (booster -> share of the state's predicted time its node passes water) decides, with the
    partition's cut-off nodes, which boosters of an emergency agent keep serving
    (:attr:`StateSet.reaches`): one is cut (the emergency strategy) when it is cut off from
    every source or every node of its normal zone is, and (known) it passes water less than
    ``CUT_SHARE`` of the time; an intact path keeps its value."""
    mon = factory.scenario.monitored_ids
    live_all = {b for g in groups for b in g}
    st = StateSet(info=s, model=model, qps={}, agent_state={}, own_nodes={}, unserved={})
    controlled = {n for v in s.controls.values() for n in v}
    downs: dict = {}      # agent -> {downstream SETPOINT booster it feeds: owning agent}
    for g in groups:
        a = agent_name(g)
        state = max((s.zone_state.get(b, "normal") for b in g), key=RANK.get, default="normal")
        st.agent_state[a] = state
        own = [n for n in mon if any(n in s.controls.get(b, []) for b in g)]
        # the global objective restricted to what the agent's inputs change: every controlled
        # node its boosters reach in this state's model (and the partition's influence), so
        # that cooperation converges to the centralised optimum
        # (coop_reach None: the agent's own nodes only, as the decentralized mode's zones:
        # without exchange, planning a neighbour's nodes while assuming its boosters hold
        # over-corrects them)
        near = (({n for b in g for n in s.influence.get(b, [])}
                 | reach_of(model, g, coop_reach)) & controlled if coop_reach is not None else set())
        nodes = tuple(n for n in mon if n in set(own) | near and n in model.nodes)
        st.own_nodes[a] = own
        st.reaches[a] = np.array([_serves(b, s, normal, flowing) for b in g])
        normal_nodes = {n for b in g for n in normal.controls.get(b, [])}
        st.unserved[a] = [n for n in mon if n in normal_nodes and n not in controlled]
        # an emergency agent whose water still reaches controlled nodes keeps serving them
        # (its zone QP on this state's model); only one with nothing left runs the strategy
        st.qps[a] = factory.make(st, a, g, nodes) if own else None
        # cooperation sees the SETPOINT active rows its boosters' chlorine reaches (the
        # downstream boosters' inflow): those boosters are pinned at the agreed plan
        down = (tuple(b for b in inflow_reach(model, g, coop_reach) if b not in g and b in live_all)
                if coop_reach is not None else ())
        downs[a] = {b: next(agent_name(h) for h in groups if b in h) for b in down}
        for owner in downs[a].values():
            st.upstream.setdefault(owner, set()).add(a)
        if st.qps[a] is not None and down:
            q = st.qps[a]
            di = np.array([model.boosters.index(b) for b in down], dtype=np.int64)
            st.prices[a] = (PredictionTerms(model.inflow_terms, di, q.bz, model.n_inputs, q.H,
                                            q.blk, q.nb), di)
    if factory.settings.cooperation.coupled_inputs:
        _couple_inputs(st, groups, downs, factory)
    return st


def _serves(b: str, s: StateInfo, normal: StateInfo, flowing: dict | None) -> bool:
    """Does booster ``b``'s water still reach its normal zone in state ``s`` (see
    :func:`state_set`)? A booster with no normal zone serves nothing."""
    zone = set(normal.controls.get(b, []))
    if not zone:
        return False
    disc = set(getattr(s, "disconnected", []) or [])
    if b not in disc and not zone <= disc:
        return True
    return flowing is not None and flowing.get(b, 0.0) >= CUT_SHARE


def _couple_inputs(st: StateSet, groups, downs: dict, factory: QPFactory) -> None:
    """Coupled input constraints (u_down >= inflow(u_up)): the upstream agent also plans the
    downstream SETPOINT boosters it feeds, with their nodes and active rows (the decision space
    augmented as in Stewart et al. 2010), so that its QP sees what its inflow costs downstream;
    it applies only its own boosters."""
    mon = factory.scenario.monitored_ids
    for g in groups:
        a = agent_name(g)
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
        st.coupled[a] = (factory.make(st, a, bz, nodes), np.arange(len(g)),
                         tuple(dict.fromkeys(owners)))


class UnservedLog:
    """Nodes of emergency zones that no booster can serve in the current state: from when, for
    how long (h) and how long out of band (h, measured), with the reason."""

    REASON = "its zone is in emergency: no booster reaches it in this state"

    def __init__(self, scenario: Scenario, dt: float):
        self.scenario, self.dt = scenario, float(dt)
        self._col = {n: i for i, n in enumerate(scenario.monitored_ids)}
        self._recs: dict[tuple, dict] = {}

    def add(self, agent: str, nodes: list, state: str, t: float, y: np.ndarray) -> None:
        """One control step at time ``t`` (s) with measurements ``y`` (monitored order)."""
        for n in nodes:
            rec = self._recs.setdefault((agent, n, state), {
                "kind": "emergency", "zone": agent, "node": n, "state": state,
                "from_h": t / 3600.0, "steps": 0,
                "out_of_band_steps": 0, "reason": self.REASON})
            rec["until_h"] = (t + self.dt) / 3600.0
            rec["steps"] += 1
            i = self._col.get(n)
            if i is not None and np.isfinite(y[i]):
                band = self.scenario.band_of(n)
                if not band.low <= y[i] <= band.high:
                    rec["out_of_band_steps"] += 1

    def records(self) -> list[dict]:
        out = []
        for rec in self._recs.values():
            r = dict(rec)
            r["duration_h"] = r["steps"] * self.dt / 3600.0
            r["out_of_band_h"] = r["out_of_band_steps"] * self.dt / 3600.0
            out.append(r)
        return out
