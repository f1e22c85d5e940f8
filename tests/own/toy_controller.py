"""A controller type added from outside the package: its settings, its module, one
registration (``register``). Each booster steps towards the band's midpoint at the worst
monitored node of the scenario: a proportional rule on the lowest reading."""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from dwqc_cli import ControllerSettings, register_controller


class ToySettings(ControllerSettings):
    label: ClassVar[str] = "toy rule"
    type: Literal["toy"] = "toy"
    gain: float = Field(0.5, ge=0, description="mg/L of booster change per mg/L of error")


class ToyController:
    drives_boosters = True

    def __init__(self, scenario, gain: float):
        self.gain = gain
        self.u = np.array([b.initial if b.initial is not None else b.u_min
                           for b in scenario.boosters], dtype=float)
        self.mid = np.array([(scenario.band_of(n).low + scenario.band_of(n).high) / 2
                             for n in scenario.monitored_ids])
        self.stats = {"toy_steps": 0}

    def make_step(self, time_s, measurements):
        y = np.asarray(measurements.chlorine, dtype=float)
        err = np.nanmin(y - self.mid) if np.isfinite(y).any() else 0.0
        self.u = self.u - self.gain * err
        self.stats["toy_steps"] += 1
        return self.u


def build(scenario, network, inputs):
    return ToyController(scenario, scenario.controller.gain)


def register():
    return register_controller(ToySettings, build)
