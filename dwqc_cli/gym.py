"""A Gymnasium environment over dwqc's plant, scenarios and faults (``pip install
'dwqc[gym]'``), so that agents trained with Stable-Baselines3, EPyT-Control or any Gymnasium
tool meet the same EPANET plant and are scored on the same KPIs as RFMPC.

One episode is one run of the scenario: each ``step(action)`` sets every booster for one
control step (scenario order; mg/L, MASS boosters mg/min; clipped to the boosters' bounds) and
advances EPANET by one control step, faults and uncertainty included. After the episode,
:meth:`DwqcEnv.kpis` gives kpis.json's figures for it (:func:`dwqc_cli.results.kpis.compute_kpis`).

Observation (float32): the monitored nodes' sensor readings (mg/L; a reading the sensors do not
give is -1), the boosters' applied values, the time of day as a fraction of 24 h. Reward: the
share of monitored nodes in band after the step, minus ``chlorine_weight`` times the mean
booster value as a fraction of its upper bound.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dwqc_cli.control.safety import resolve_safety_zone
from dwqc_cli.pipeline import load_checked
from dwqc_cli.plant import EpanetPlant
from dwqc_cli.results.kpis import compute_kpis
from dwqc_cli.simulate.loop import RunRecord

DAY_S = 86400.0
MISSING = -1.0        # the observation of a reading the sensors do not give
MAX_READING = 100.0   # mg/L: the observation's upper bound (20x drinking water's 5 mg/L limit)


class DwqcEnv(gym.Env):
    """The scenario's plant as a Gymnasium environment (see the module).

    Parameters
    ----------
    scenario
        A scenario file (or a loaded one).
    overrides
        Dotted scenario keys -> values, as ``dwqc simulate --set``.
    chlorine_weight
        Weight of the chlorine term in the reward (per unit of mean booster value / bound).
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Path, overrides: Mapping[str, Any] | None = None,
                 chlorine_weight: float = 0.1):
        self.loaded, self.net = load_checked(scenario, overrides)
        sc = self.scenario = self.loaded.scenario
        if not sc.boosters or not sc.monitored:
            raise ValueError("the environment needs boosters (actions) and monitored nodes")
        self.chlorine_weight = float(chlorine_weight)
        self.lo = np.array([b.u_min for b in sc.boosters], dtype=np.float32)
        self.hi = np.array([b.u_max for b in sc.boosters], dtype=np.float32)
        self.band_lo = np.array([sc.band_of(n).low for n in sc.monitored_ids])
        self.band_hi = np.array([sc.band_of(n).high for n in sc.monitored_ids])
        self.action_space = spaces.Box(self.lo, self.hi, dtype=np.float32)
        nm = len(sc.monitored)
        low = np.concatenate([np.full(nm, MISSING), self.lo, [0.0]]).astype(np.float32)
        high = np.concatenate([np.full(nm, MAX_READING), self.hi, [1.0]]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.safety_zone = resolve_safety_zone(sc, None, self.net)[0]
        self.plant: EpanetPlant | None = None
        self._rows: list = []

    # -- gymnasium ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start the run again (a fresh EPANET plant). ``seed`` reseeds the scenario's
        uncertainty and sensor noise (the plant is otherwise deterministic)."""
        super().reset(seed=seed)
        self.close()
        sc = self.scenario
        if seed is not None:
            sc = sc.model_copy(update={"uncertainty": sc.uncertainty.model_copy(
                update={"seed": int(seed)})})
        self.plant = EpanetPlant(sc, self.net, drive_boosters=True).__enter__()
        meas = self.plant.reset()
        self._rows = [meas]
        return self._obs(meas), self._info(meas)

    def step(self, action):
        """One control step with the boosters at ``action``."""
        if self.plant is None:
            raise RuntimeError("call reset() before step()")
        u = np.clip(np.asarray(action, dtype=float).reshape(self.lo.shape), self.lo, self.hi)
        meas = self.plant.step(u)
        self._rows.append(meas)
        y = np.asarray(meas.chlorine_true, dtype=float)
        in_band = float(np.mean((y >= self.band_lo) & (y <= self.band_hi)))
        cost = float(np.mean(u / np.maximum(self.hi, 1e-12)))
        done = bool(self.plant.finished or self.plant.k >= self.plant.n_steps)
        return (self._obs(meas), in_band - self.chlorine_weight * cost, done, False,
                self._info(meas))

    def close(self):
        if self.plant is not None:
            self.plant.__exit__(None, None, None)
            self.plant = None

    # -- dwqc --------------------------------------------------------------------------------
    def record(self) -> RunRecord:
        """The episode so far as a run record (what ``dwqc_cli.run`` records)."""
        if not self._rows:
            raise RuntimeError("no episode yet: call reset() and step()")
        rows, sc, net = self._rows, self.scenario, self.net
        qn = [net.node_index(i) for i in dict.fromkeys(sc.monitored_ids + sc.booster_ids)]
        inj = np.array([m.injection for m in rows[1:]] + [rows[-1].injection], dtype=float)
        plant = self.plant
        return RunRecord(
            scenario=sc, network=net, times=np.array([m.time_s for m in rows]),
            chlorine=np.array([m.chlorine_true for m in rows]),
            chlorine_measured=np.array([m.chlorine for m in rows]), injection=inj,
            node_quality=np.array([m.node_quality[qn] for m in rows]),
            quality_nodes=tuple(net.node_ids[i] for i in qn),
            flow=np.array([m.flow_true for m in rows]),
            pressure=np.array([m.pressure_true for m in rows]),
            injected_kg=(plant.injected_mass_kg() if plant is not None
                         else np.zeros(len(sc.boosters))),
            fault_events=list(plant.switch.events) if plant is not None else [],
            warnings=list(plant.warnings) if plant is not None else [],
            step_seconds=np.zeros(len(rows) - 1), safety_zone=dict(self.safety_zone))

    def kpis(self) -> dict:
        """kpis.json's figures for the episode so far (in band, tightened band, chlorine)."""
        return compute_kpis(self.record())

    def _obs(self, meas) -> np.ndarray:
        y = np.asarray(meas.chlorine, dtype=float)
        y = np.where(np.isfinite(y), np.clip(y, 0.0, MAX_READING), MISSING)
        u = np.clip(np.asarray(meas.injection, dtype=float), self.lo, self.hi)
        day = (float(meas.time_s) % DAY_S) / DAY_S
        return np.concatenate([y, u, [day]]).astype(np.float32)

    @staticmethod
    def _info(meas) -> dict:
        return {"time_s": float(meas.time_s)}
