"""Sensor faults: corrupt measurements, never the plant (pure NumPy, no EPANET)."""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.models import SensorFault
from dwqc_cli.config.units import active_between


class SensorFaults:
    """Applies the scenario's sensor faults to measured arrays at time ``t`` (s).

    ``index`` maps each fault to the position of its sensor in the measured array of its
    variable (monitored-node order for chlorine, node order for pressure, link order for flow)."""

    def __init__(self, faults: list[SensorFault], index: dict[str, int]):
        self.faults = faults
        self.index = index
        self._last: dict[str, float] = {}
        self._rng = {f.id: np.random.default_rng(f.seed) for f in faults}

    def apply(self, t: float, variable: str, values: np.ndarray) -> np.ndarray:
        """Return a corrupted copy of ``values`` (true readings of ``variable`` at ``t``)."""
        out = values
        copied = False
        for f in self.faults:
            if f.variable != variable:
                continue
            i = self.index[f.id]
            active = active_between(f.start, f.end, t)
            if not active:
                if t < f.start:
                    self._last[f.id] = float(values[i])
                continue
            if not copied:
                out = values.copy()
                copied = True
            if f.kind == "bias":
                out[i] = values[i] + f.magnitude
            elif f.kind == "drift":
                out[i] = values[i] + f.magnitude * (t - f.start) / 3600.0
            elif f.kind == "stuck":
                out[i] = f.value if f.value is not None else self._last.get(f.id, float(values[i]))
            elif f.kind == "dropout":
                out[i] = np.nan
            elif f.kind == "noise":
                out[i] = values[i] + self._rng[f.id].normal(0.0, f.magnitude)
        return out
