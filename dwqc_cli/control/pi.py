"""Per-booster PI on the zone's worst node (``controller.type: pi``) — the operator's first try.

Each booster b controls the monitored nodes the partition gives it in the normal state (a
booster that controls none holds its initial value). Every control step its *worst* node is the one with the smallest margin to its band,
min(y - low, high - y); the error is e = reference - y_worst (mg/L, reference default the band
midpoint), and

    u_b = u_b(0) + kp * e + ki_per_h * integral(e dt in hours),

clipped to [u_min, u_max] with conditional integration (no wind-up while saturated). NaN
readings are ignored (the integral holds)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dwqc_cli.config.models import PISettings, Scenario
from dwqc_cli.control.base import ControllerOutputs
from dwqc_cli.planning.values import initial_values
from dwqc_cli.control.inputs import ControllerInputs
from dwqc_cli.errors import ScenarioError


@dataclass
class PIControl:
    """See module docstring. ``nodes[b]`` = indices into the scenario's monitored list."""

    scenario: Scenario
    nodes: list[np.ndarray]
    u0: np.ndarray
    kp: float
    ki_per_h: float
    ref: np.ndarray          # (M,) per monitored node
    lo: np.ndarray
    hi: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    dt_h: float
    drives_boosters: bool = True
    stats: dict = field(default_factory=lambda: {"solve_ms": [], "iterations": [],
                                                  "infeasible_steps": 0})

    def __post_init__(self) -> None:
        self.integral = np.zeros(len(self.nodes))

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        y = np.asarray(measurements.chlorine, dtype=float)
        u = self.u0.copy()
        for b, idx in enumerate(self.nodes):
            if idx.size == 0:
                continue
            yy = y[idx]
            ok = np.isfinite(yy)
            if not ok.any():
                u[b] = self.u0[b] + self.kp * 0.0 + self.ki_per_h * self.integral[b]
                continue
            margin = np.minimum(yy - self.lo[idx], self.hi[idx] - yy)
            margin[~ok] = np.inf
            w = int(np.argmin(margin))
            e = self.ref[idx][w] - yy[w]
            trial = self.integral[b] + e * self.dt_h
            raw = self.u0[b] + self.kp * e + self.ki_per_h * trial
            if self.u_min[b] < raw < self.u_max[b] or (raw >= self.u_max[b] and e < 0) \
                    or (raw <= self.u_min[b] and e > 0):
                self.integral[b] = trial
            u[b] = self.u0[b] + self.kp * e + self.ki_per_h * self.integral[b]
        return np.clip(u, self.u_min, self.u_max)

    def outputs(self) -> ControllerOutputs:
        return ControllerOutputs()


def build_pi(scenario: Scenario, network, inputs: ControllerInputs) -> PIControl:
    """``controller.type: pi`` on the normal state's partition (``inputs.states``)."""
    c: PISettings = scenario.controller
    mon = scenario.monitored_ids
    normal = inputs.normal
    if normal is None:
        raise ScenarioError("the PI controller needs the partition of the normal state",
                            field="controller.type", fix="check the network's hydraulics (dwqc partition)")
    controls = normal.controls
    nodes = [np.array([mon.index(n) for n in controls.get(b, []) if n in mon], dtype=np.int64)
             for b in scenario.booster_ids]
    lo = np.array([scenario.band_of(n).low for n in mon])
    hi = np.array([scenario.band_of(n).high for n in mon])
    ref = np.full(len(mon), c.reference) if c.reference is not None else (lo + hi) / 2
    return PIControl(scenario=scenario, nodes=nodes, u0=initial_values(scenario, network),
                     kp=c.kp, ki_per_h=c.ki_per_h, ref=ref, lo=lo, hi=hi,
                     u_min=np.array([b.u_min for b in scenario.boosters]),
                     u_max=np.array([b.u_max for b in scenario.boosters]),
                     dt_h=float(scenario.time.control_step) / 3600.0)
