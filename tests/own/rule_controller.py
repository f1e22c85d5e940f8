"""A rule-based controller a utility might write (``controller: {type: python, object:
"rule_controller.py:LowestNodeRule"}``): raise every booster when the lowest monitored reading is
below the band's lower quarter, lower it above its upper quarter."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, Field


class LowestNodeRule:
    label = "lowest-node rule"

    class Settings(BaseModel):
        step: float = Field(0.02, gt=0, description="mg/L per control step")

    def __init__(self, scenario, network, inputs, step: float):
        self.step = step
        self.u = np.array([b.initial if b.initial is not None else b.u_min
                           for b in scenario.boosters], dtype=float)
        lo = np.array([scenario.band_of(n).low for n in scenario.monitored_ids])
        hi = np.array([scenario.band_of(n).high for n in scenario.monitored_ids])
        self.low, self.high = lo + (hi - lo) / 4, hi - (hi - lo) / 4

    def make_step(self, time_s, measurements):
        y = np.asarray(measurements.chlorine, dtype=float)
        if np.any(y < self.low):
            self.u = self.u + self.step
        elif np.all(y > self.high):
            self.u = self.u - self.step
        return self.u
