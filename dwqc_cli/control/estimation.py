"""Output-disturbance estimation (the estimator of the loop, do-mpc style).

The controllers' models are identified on the nominal plant; what they miss (demand and decay
mismatch, a sensor bias, the model's own error) is absorbed by a constant output bias per
monitored node, re-estimated every control step from the model's one-step prediction:

    d <- d + g (y_meas - y_hat - d)

with ``y_hat`` the model's prediction of y(k0) from the inputs applied up to k0 - 1 and ``g`` the
filter gain (``controller.feedback_gain``; 1 = the last residual). A NaN reading (sensor
dropout) keeps the node's estimate. Units: mg/L.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.control.prediction import PredictionTerms


class OutputBias:
    """The bias estimate of one model's outputs.

    ``monitored`` are the scenario's monitored node ids in measurement order; nodes the model
    does not have are ignored. :attr:`value` (n_outputs,) is the current estimate, mg/L."""

    def __init__(self, model, monitored: list[str], gain: float):
        self.model = model
        self.gain = float(gain)
        self._predictor = PredictionTerms.for_outputs(model.terms, model.n_outputs, model.n_inputs)
        self._cols = np.array([model.nodes.index(n) if n in model.nodes else -1 for n in monitored],
                              dtype=np.int64)
        self.value = np.zeros(model.n_outputs)

    def predict(self, k0: int, u_past: np.ndarray) -> np.ndarray:
        """The model's y(k0) (n_outputs,) from ``u_past`` (k0, B): the inputs applied before
        k0, in model booster order."""
        m = self.model
        return m.free[min(k0, m.n_steps - 1)] + self._predictor.one_step(k0, u_past)

    def update(self, k0: int, u_past: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Fold in the measurements ``y`` (monitored order, NaN = no reading) at step k0 and
        return the new estimate."""
        y_hat = self.predict(k0, u_past)
        d_new = self.value.copy()
        ok = (self._cols >= 0) & np.isfinite(y)
        cols = self._cols[ok]
        d_new[cols] = y[ok] - y_hat[cols]
        self.value = self.value + self.gain * (d_new - self.value)
        return self.value


def model_inputs(applied: np.ndarray, measurements, setpoint: np.ndarray,
                 booster_node_idx: np.ndarray) -> np.ndarray:
    """What the identified model's inputs were over the last step, mg/L (scenario booster
    order): the values applied, except a SETPOINT booster whose measured outlet is above its
    set-point (inactive: its inflow exceeded the set-point, outlet = max(u, inflow)) takes the
    outlet. Identification's regressors are those outlets (sampled at the step's end), so the
    history the predictions and the bias estimate run on must be the same; with the set-point
    instead, every node downstream of an inactive booster is predicted from water it never
    got (BWSN-1's JUNCTION-116 at 0.40 mg/L predicted, 0.50 delivered)."""
    applied = np.asarray(applied, dtype=float)
    q = getattr(measurements, "node_quality", None)
    if q is None or not np.any(setpoint):
        return applied
    outlet = np.asarray(q, dtype=float)[booster_node_idx]
    return np.where(setpoint & np.isfinite(outlet), np.maximum(applied, outlet), applied)
