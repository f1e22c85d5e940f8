"""The controller protocol, the baselines (``none``, ``constant``) and the factory."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dwqc_cli.config.models import ConstantController, NoneController, Scenario
from dwqc_cli.errors import NotBuiltError


class Controller(Protocol):
    """One block of the loop (do-mpc style). ``stats`` is merged into the run's KPIs."""

    drives_boosters: bool

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray | None: ...


@dataclass
class NoControl:
    """The .inp's own sources act as they are (uncontrolled baseline)."""

    drives_boosters: bool = False
    stats: dict = field(default_factory=dict)

    def make_step(self, time_s: float, measurements: Any) -> None:
        return None


@dataclass
class ConstantControl:
    """Every booster held at ``values`` (mg/L)."""

    values: np.ndarray
    drives_boosters: bool = True
    stats: dict = field(default_factory=dict)

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        return self.values


def initial_values(scenario: Scenario, network) -> np.ndarray:
    """Each booster's value at t = 0: ``initial``, else the .inp's source strength, else u_min."""
    out = []
    for b in scenario.boosters:
        if b.initial is not None:
            out.append(b.initial)
        elif b.node in network.sources:
            out.append(min(max(network.sources[b.node][1], b.u_min), b.u_max))
        else:
            out.append(b.u_min)
    return np.array(out, dtype=float)


def build_controller(scenario: Scenario, network, **context: Any) -> Controller:
    """The controller a scenario asks for. ``context`` carries stage outputs (models, partition)
    that model-based controllers need."""
    c = scenario.controller
    if isinstance(c, NoneController):
        return NoControl()
    if isinstance(c, ConstantController):
        vals = initial_values(scenario, network)
        for k, b in enumerate(scenario.boosters):
            if b.node in c.values:
                vals[k] = c.values[b.node]
        return ConstantControl(values=vals)
    builder = _BUILDERS.get(c.type)
    if builder is None:
        raise NotBuiltError(f"controller type '{c.type}' is not built yet in this version",
                            field="controller.type", fix="use 'none' or 'constant' for now")
    return builder(scenario, network, **context)


# Later stages register model-based controllers here: type name -> factory(scenario, net, **ctx)
_BUILDERS: dict[str, Any] = {}


def register(type_name: str):
    def deco(factory):
        _BUILDERS[type_name] = factory
        return factory
    return deco
