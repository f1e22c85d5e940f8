"""Fault-state switching for the centralized and decentralized RFMPC (thesis ch. 5 for every
mode).

``controller: {type: rfmpc, mode: centralized | decentralized}`` on a scenario with plant
faults: fault-free, the mode's own controller runs (:class:`~dwqc_cli.control.rfmpc.RFMPC`,
unchanged); from the step a fault is assessed (oracle or residual detection) until the
supervisor has engaged the normal state again, the same agents' controllers of the identified
fault-state models take over, with the switching of the distributed controller (hold, soft
blend of the old and new controllers, emergency strategy per agent):
:class:`~dwqc_cli.control.dssrfmpc.DSSRFMPC` with the mode's agents — one agent over every
live booster (centralized) or the ``agents`` regions / zones without exchange
(decentralized, ``cooperation.exchange: false``). Before, the two kept the normal-state model
and planned through the fault. Decentralized, only the agents whose zone the fault disturbs
switch: an agent whose zone stays normal (and steady) keeps the normal-state controller's
values, whose model is the one identified for its water (on the benchmark's pump-201 failure
the fault-state model fits nodes 13/15/16 2-3x worse: in band 0.9941 switching every agent,
0.9981 switching the disturbed ones).

Both controllers see every step's measurements (:meth:`RFMPC.observe`,
:meth:`DSSRFMPC.observe`): the history and the bias estimates stay current whichever acts. At
the hand-over the fault-state controller starts from the normal controller's last agreed
plan (its hold phase applies it); at a detected repair the normal controller's bias washes
out over its model's memory (:class:`~dwqc_cli.control.estimation.OutputBias`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.control.agents import agent_groups
from dwqc_cli.control.base import ControllerOutputs
from dwqc_cli.control.cooperation import COOP_REACH
from dwqc_cli.control.dssrfmpc import DSSRFMPC
from dwqc_cli.control.factory import build_dssrfmpc
from dwqc_cli.control.inputs import ControllerInputs
from dwqc_cli.control.rfmpc import RFMPC


@dataclass
class FaultSwitched:
    """The mode's normal-state RFMPC, and its fault-state controllers from a fault's
    assessment to the normal state's re-engagement (see the module docstring)."""

    normal: RFMPC
    faulted: DSSRFMPC
    selective: bool = False      # decentralized: only the agents the fault disturbs switch
    booster_ids: tuple = ()      # scenario booster order (for the selective merge)
    drives_boosters: bool = True
    steps_faulted: int = 0
    handovers: list = field(default_factory=list)     # {time_s, to}: who acts from then
    kept_normal: dict = field(default_factory=dict)   # booster -> faulted steps it kept the
    #                                                   normal controller (selective)

    @property
    def supervisor(self):
        """The fault management and supervisory units (of the fault-state controllers)."""
        return self.faulted.supervisor

    @property
    def bias(self) -> np.ndarray:
        """The normal controller's output-bias estimate, mg/L."""
        return self.normal.bias

    @property
    def stats(self) -> dict:
        """The normal controller's statistics, with the fault-state controllers' under
        ``fault_states``."""
        f = self.faulted.stats
        keep = ("mode", "agents", "states", "switching", "fault_detection", "emergency_strategy",
                "sets_intersect")
        return {**self.normal.stats,
                "fault_states": {**{k: f[k] for k in keep if k in f},
                                 "steps": self.steps_faulted, "handovers": list(self.handovers),
                                 "kept_normal_steps": dict(self.kept_normal)}}

    def held_response(self, k0: int, booster: int, value: float) -> np.ndarray:
        """The normal controller's :meth:`RFMPC.held_response` (the governor's evidence after a
        repair: the normal-state model is the one for the plant then)."""
        return self.normal.held_response(k0, booster, value)

    def _in_fault(self, status: dict) -> bool:
        return bool(self.supervisor.known) or any(st.phase != "steady" or st.faults
                                                  for st in status.values())

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        """Booster values (scenario order, mg/L) for the step starting at ``time_s``."""
        t_step = time.perf_counter()
        before = self.supervisor.known
        k0, y, status = self.faulted.observe(time_s, measurements)
        self.normal.observe(k0, measurements)
        known = self.supervisor.known
        if known != before:                       # the normal controller's bias too
            if not before:
                self.normal.estimator.leave()
                self.normal.plan_is_stale()
            elif not known:
                self.normal.estimator.returned(k0)
        acting = "faulted" if self._in_fault(status) else "normal"
        if not self.handovers or self.handovers[-1]["to"] != acting:
            if acting == "faulted":               # its hold phase applies the normal plan
                self.faulted.plan = self.normal.plan(k0)
            self.handovers.append({"time_s": float(time_s), "to": acting})
        if acting == "normal":
            u = self.normal.act(k0, time_s, measurements)
        else:
            u = self._faulted_act(k0, time_s, y, status, measurements, t_step)
        # no fault known (normal, or blending back after a repair): for the normal model's
        # memory after the repair each booster stays between its plan and its constant
        return u if known else self.normal.after_repair(k0, np.asarray(u, dtype=float),
                                                        measurements)

    def _faulted_act(self, k0: int, time_s: float, y, status: dict, measurements: Any,
                     t_step: float) -> np.ndarray:
        """The fault-state controllers' values (scenario order, mg/L); decentralized, the
        agents the fault leaves normal keep the normal controller's."""
        self.steps_faulted += 1
        u = self.faulted.act(k0, time_s, y, status, measurements, t_step)
        if not self.selective:
            return u
        # agents whose zone the fault leaves normal (and not switching) keep the normal-state
        # controller: its model is the one identified for their water
        keep = [self.booster_ids.index(b) for a, st in status.items()
                if st.state == "normal" and st.phase == "steady"
                for b in self.faulted.agent_boosters.get(a, ()) if b in self.booster_ids]
        if not keep:
            return u
        u_n = self.normal.act(k0, time_s, measurements)
        u = np.array(u, dtype=float, copy=True)
        u[keep] = np.asarray(u_n, dtype=float)[keep]
        for i in keep:
            b = self.booster_ids[i]
            self.kept_normal[b] = self.kept_normal.get(b, 0) + 1
        return u

    def outputs(self) -> ControllerOutputs:
        """The normal controller's records and the fault-state controllers' (states.parquet,
        switching and operational-state events, unserved nodes). Not their cooperation
        (cooperation.parquet, ``solver.cooperation_*``): these agents exchange no plans (one
        agent centralized, none shared decentralized), so it would read one sweep a step."""
        a, b = self.normal.outputs(), self.faulted.outputs()
        tables = {k: v for k, v in b.tables.items() if k != "cooperation.parquet"}
        solver = {k: v for k, v in b.solver.items()
                  if not k.startswith(("cooperation_", "cost_ratio_", "centralized_at_"))}
        return ControllerOutputs(tables={**a.tables, **tables},
                                 documents={**a.documents, **b.documents},
                                 kpis={**a.kpis, **b.kpis}, solver={**a.solver, **solver},
                                 warnings=list(dict.fromkeys(a.warnings + b.warnings)))


def has_fault_states(inputs: ControllerInputs) -> bool:
    """Do the inputs hold an identified model and a partition of some fault state?"""
    return any(s.faults and s.name in inputs.models for s in inputs.states)


def build_fault_switched(scenario: Scenario, network, inputs: ControllerInputs,
                         normal: RFMPC) -> FaultSwitched:
    """``normal`` (the centralized or decentralized RFMPC) with the fault-state controllers of
    the same mode."""
    c = scenario.controller
    groups, reach = None, COOP_REACH
    if c.mode == "centralized":
        infos = [s for s in inputs.states if s.name in inputs.models]
        live = tuple(b for g in agent_groups(infos, list(scenario.booster_ids), "zone")
                     for b in g)
        groups = [live] if live else None
    else:
        # no exchange, and each agent over its own nodes (the decentralized RFMPC's zones)
        c = c.model_copy(update={"cooperation": c.cooperation.model_copy(
            update={"exchange": False})})
        reach = None
    sc = scenario.model_copy(update={"controller": c})
    faulted = build_dssrfmpc(sc, network, inputs, groups=groups, coop_reach=reach)
    return FaultSwitched(normal=normal, faulted=faulted,
                         selective=scenario.controller.mode == "decentralized",
                         booster_ids=tuple(scenario.booster_ids))
