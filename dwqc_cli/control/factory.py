"""The controller factory: the scenario's controller built from the stages' typed outputs."""

from __future__ import annotations

from dataclasses import replace

from dwqc_cli.config.models import (ConstantSettings, NoneSettings, PISettings, RFMPCSettings,
                                    Scenario)
from dwqc_cli.control.base import ConstantControl, Controller, NoControl, initial_values
from dwqc_cli.control.dssrfmpc import build_dssrfmpc
from dwqc_cli.control.inputs import ControllerInputs
from dwqc_cli.control.pi import build_pi
from dwqc_cli.control.rfmpc import build_rfmpc
from dwqc_cli.control.safety import resolve_safety_zone
from dwqc_cli.errors import NotBuiltError


def build_controller(scenario: Scenario, network, inputs: ControllerInputs | None = None
                     ) -> Controller:
    """The controller a scenario asks for, built from the stages' outputs ``inputs`` (models,
    partition, predicted hydraulics, resolved safety zone; see
    :func:`dwqc_cli.control.inputs.needs` for which a controller reads). Inputs without a
    safety zone get it resolved here (:func:`~dwqc_cli.control.safety.resolve_safety_zone`)."""
    c = scenario.controller
    inputs = inputs or ControllerInputs()
    if not inputs.safety_zone:
        sz, warns = resolve_safety_zone(scenario, inputs.models, network)
        inputs = replace(inputs, safety_zone=sz, warnings=tuple(inputs.warnings) + tuple(warns))
    if isinstance(c, NoneSettings):
        return NoControl()
    if isinstance(c, ConstantSettings):
        vals = initial_values(scenario, network)
        for k, b in enumerate(scenario.boosters):
            if b.node in c.values:
                vals[k] = c.values[b.node]
        return ConstantControl(values=vals)
    if isinstance(c, PISettings):
        return build_pi(scenario, network, inputs)
    if isinstance(c, RFMPCSettings):
        if c.mode == "distributed":
            return build_dssrfmpc(scenario, network, inputs)
        return build_rfmpc(scenario, network, inputs)
    raise NotBuiltError(f"controller type '{c.type}' is not built in this version",
                        field="controller.type", fix="use none, constant, pi or rfmpc")
