"""Output-disturbance estimation (the estimator of the loop, do-mpc style).

The controllers' models are identified on the nominal plant; what they miss (demand and decay
mismatch, a sensor bias, the model's own error) is absorbed by a constant output bias per
monitored node, re-estimated every control step from the model's one-step prediction:

    d <- d + g (y_meas - y_hat - d)

with ``y_hat`` the model's prediction of y(k0) from the inputs applied up to k0 - 1 and ``g`` the
filter gain (``controller.feedback_gain``; 1 = the last residual). A NaN reading (sensor
dropout) keeps the node's estimate. Units: mg/L.

At a detected repair (the controller returns to a state it left) the estimate of that state's
model was folded in while the plant was in another state: the water still in the pipes at the
repair is fault-state water, so the residual is a transient that washes out over the model's
memory (the longest delay of a node's terms: every input it still sees then was applied after
the repair), not a disturbance to hold over a day's horizon. :meth:`OutputBias.at` gives the
prediction's bias per horizon step: while such a washout runs, the current estimate at the
first step, going linearly to the estimate the state had when it was left (its steady model
mismatch) at the end of each node's memory; otherwise the current estimate at every step.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.bands import delivered
from dwqc_cli.control.prediction import PredictionTerms

LEAVE_LAG_STEPS = 2     # the anchor kept at a state's exit: the estimate this many steps before
#                         the change was assessed (detection within 2 control steps)


class OutputBias:
    """The bias estimate of one model's outputs.

    ``monitored`` are the scenario's monitored node ids in measurement order; nodes the model
    does not have are ignored. :attr:`value` (n_outputs,) is the current estimate, mg/L."""

    def __init__(self, model, monitored: list[str], gain: float):
        self.model = model
        self.gain = float(gain)
        self._predictor = PredictionTerms.for_outputs(model.terms, model.n_outputs, model.n_inputs)
        it = getattr(model, "inflow_terms", None)
        self.inflow = (PredictionTerms.for_outputs(it, model.n_inputs, model.n_inputs)
                       if it is not None and len(it) else None)
        self._cols = np.array([model.nodes.index(n) if n in model.nodes else -1 for n in monitored],
                              dtype=np.int64)
        self.value = np.zeros(model.n_outputs)
        # per output: control steps until an input no longer reaches it (its longest delay + 1)
        mem = np.ones(model.n_outputs, dtype=np.int64)
        t = model.terms
        if len(t):
            np.maximum.at(mem, t.row, t.d + 1)
        self.memory = mem
        self._recent: list[np.ndarray] = []     # the last LEAVE_LAG_STEPS + 1 estimates
        self._anchor: np.ndarray | None = None  # the estimate when the state was left
        self._k_return: int | None = None       # the step the state was re-entered
        self.returns: list[int] = []            # every such step (the run's record)

    def predict(self, k0: int, u_past: np.ndarray) -> np.ndarray:
        """The model's y(k0) (n_outputs,) from ``u_past`` (k0, B): the inputs applied before
        k0, in model booster order."""
        m = self.model
        return m.free[min(k0, m.n_steps - 1)] + self._predictor.one_step(k0, u_past)

    def change(self, k0: int, u_past: np.ndarray, u_alt: np.ndarray) -> np.ndarray:
        """The model's change of y(k0) had the inputs been ``u_alt`` instead of ``u_past``
        (both (k0, B), model booster order): (M,) in monitored order, mg/L; 0 at a node the
        model does not have. The free response cancels: only the input terms count."""
        d = self._predictor.one_step(k0, u_alt) - self._predictor.one_step(k0, u_past)
        out = np.zeros(self._cols.size)
        ok = self._cols >= 0
        out[ok] = np.asarray(d, dtype=float)[self._cols[ok]]
        return out

    def update(self, k0: int, u_past: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Fold in the measurements ``y`` (monitored order, NaN = no reading) at step k0 and
        return the new estimate."""
        y_hat = self.predict(k0, u_past)
        d_new = self.value.copy()
        ok = (self._cols >= 0) & np.isfinite(y)
        cols = self._cols[ok]
        d_new[cols] = y[ok] - y_hat[cols]
        self.value = self.value + self.gain * (d_new - self.value)
        self._recent = (self._recent + [self.value.copy()])[-(LEAVE_LAG_STEPS + 1):]
        return self.value

    def leave(self) -> None:
        """The controller leaves this model's state: keep its estimate from before the fault
        (``LEAVE_LAG_STEPS`` before the assessment) as the anchor a later return washes to."""
        self._anchor = (self._recent[0] if self._recent else self.value).copy()
        self._k_return = None

    def returned(self, k0: int) -> None:
        """The controller is back in this model's state from step ``k0`` (a detected repair):
        the washout of :meth:`at` starts. No-op for a state never left."""
        if self._anchor is not None:
            self._k_return = int(k0)
            self.returns.append(int(k0))

    def at(self, k0: int, H: int) -> np.ndarray:
        """The bias to add to the prediction from step ``k0``: (n_outputs,) (every horizon
        step alike), or (H, n_outputs) while a washout after a return runs (see the module
        docstring), mg/L."""
        if self._k_return is None or self._anchor is None:
            return self.value
        left = self._k_return + self.memory - int(k0)        # (n,) washout steps left
        if np.all(left <= 0):
            self._k_return = None
            return self.value
        j = np.arange(H)[:, None]
        w = np.clip((left[None, :] - j) / np.maximum(left, 1)[None, :], 0.0, 1.0)
        prof = self._anchor + (self.value - self._anchor) * w
        return np.where(left[None, :] > 0, prof, self.value[None, :])


def held_inputs(u_past: np.ndarray, passed: np.ndarray, col: int, value: float,
                applied: np.ndarray | None = None, inflow=None, since: int = 0) -> np.ndarray:
    """The model inputs had booster ``col`` been held at ``value`` throughout.

    Parameters
    ----------
    u_past : (k0, B) array
        The model inputs applied before step k0 (outlets of SETPOINT boosters), mg/L.
    passed : (k0, B) bool array
        A SETPOINT booster passed its inflow at that step (outlet above what was applied:
        the outlet is its inflow). ``col`` passing then would have passed it at ``value`` too,
        so its input is at least the outlet there.
    col : int
        The booster held (model booster order).
    value : float
        Its value, mg/L (MASS boosters mg/min).
    applied : (k0, B) array, optional
        What was applied, mg/L. With ``inflow``: the SETPOINT boosters downstream that passed
        their inflow pass the inflow the change brings them (outlet = max(applied, inflow)),
        so the water of ``col`` reaches their nodes through them (one level).
    inflow : PredictionTerms, optional
        The model's one-step inflow predictor (rows = boosters).
    since : int
        The downstream outlets are recomputed from this step on only (the steps before it are
        beyond the memory of the output asked for).

    Returns
    -------
    (k0, B) array, mg/L.
    """
    alt = np.array(u_past, dtype=float, copy=True)
    if not alt.size:
        return alt
    alt[:, col] = np.where(passed[:, col], np.maximum(value, alt[:, col]), value)
    if applied is None or inflow is None:
        return alt
    down = [j for j in range(alt.shape[1]) if j != col and passed[:, j].any()]
    if not down:
        return alt
    for i in np.nonzero(passed[:, down].any(axis=1))[0]:
        if i < since:
            continue
        d_in = inflow.one_step(int(i), alt[:i]) - inflow.one_step(int(i), u_past[:i])
        for j in down:
            if passed[i, j]:
                alt[i, j] = max(applied[i, j], u_past[i, j] + d_in[j])
    return alt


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
    return delivered(applied, np.asarray(q, dtype=float)[booster_node_idx], setpoint)
