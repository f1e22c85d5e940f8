"""The built-in controller types' registrations (:mod:`dwqc_cli.control.registry`): none,
constant, pi, rfmpc (centralized / decentralized / distributed), clairvoyant and python (your
own class, :mod:`dwqc_cli.control.external`)."""

from __future__ import annotations

from dwqc_cli.config.models import (ClairvoyantSettings, ConstantSettings, NoneSettings,
                                    PISettings, PythonSettings, RFMPCSettings, Scenario)
from dwqc_cli.control.base import ConstantControl, NoControl
from dwqc_cli.planning.values import initial_values
from dwqc_cli.control.external import build_external, external_needs
from dwqc_cli.control.factory import build_dssrfmpc
from dwqc_cli.control.faultswitch import build_fault_switched, has_fault_states
from dwqc_cli.control.pi import build_pi
from dwqc_cli.control.registry import register_controller
from dwqc_cli.control.rfmpc import build_rfmpc


def _none(scenario: Scenario, network, inputs) -> NoControl:
    return NoControl()


def _constant(scenario: Scenario, network, inputs) -> ConstantControl:
    vals = initial_values(scenario, network)
    for k, b in enumerate(scenario.boosters):
        if b.node in scenario.controller.values:
            vals[k] = scenario.controller.values[b.node]
    return ConstantControl(values=vals)


def _clairvoyant(scenario: Scenario, network, inputs):
    from dwqc_cli.control.clairvoyant import build_clairvoyant
    return build_clairvoyant(scenario, network, scenario.controller)


def _rfmpc(scenario: Scenario, network, inputs):
    c = scenario.controller
    if c.mode == "distributed":
        ctrl = build_dssrfmpc(scenario, network, inputs, pin=True)
    else:
        ctrl = build_rfmpc(scenario, network, inputs)
        if has_fault_states(inputs):    # the same mode's controllers of the fault states
            ctrl = build_fault_switched(scenario, network, inputs, ctrl)
    if c.governor.enabled and network is not None and inputs.normal is not None:
        from dwqc_cli.control.governor import Governed    # no harm against constant dosing
        yc = inputs.plan.y_constant if inputs.plan is not None else None
        return Governed.of(ctrl, scenario, network, inputs.normal.controls, yc)
    return ctrl


def _rfmpc_needs(c: RFMPCSettings) -> set[str]:
    out = {"partition", "models"}
    if c.feedforward == "plant_schedule" and c.objective == "tracking":
        out.add("plan")         # (the economic objective has no anchor and no reference)
    # (the predicted hydraulics also tell which boosters pass water in each fault state)
    out.add("hydraulics")
    return out


register_controller(NoneSettings, _none)
register_controller(ConstantSettings, _constant)
register_controller(PISettings, build_pi, lambda c: {"partition"})
register_controller(RFMPCSettings, _rfmpc, _rfmpc_needs)
register_controller(ClairvoyantSettings, _clairvoyant)
register_controller(PythonSettings, build_external, external_needs)
