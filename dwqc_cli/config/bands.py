"""The band and the evaluation window as arrays: one primitive each, used by planning, the
KPIs and the generator alike (so that "in band" and "in the window" mean one thing)."""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.checks import evaluation_window

IN_BAND_TOL = 1e-9
"""mg/L: a value this close outside a band's edge still counts as in band (float noise only)."""

SETPOINT_PASS_TOL = 1e-3
"""mg/L: a SETPOINT booster whose outlet reads this much above its set-point passed a higher
inflow on (it was inactive over the step): one test for the MPC, its plan and the clairvoyant
schedule."""


def delivered(applied: np.ndarray, outlet: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
    """What the boosters delivered over a step: the identified model's input.

    Parameters
    ----------
    applied : (..., B) array
        The values applied (set-points or doses), mg/L (MASS mg/min).
    outlet : (..., B) array
        Chlorine at the boosters' nodes at the step's end, mg/L (NaN: unknown).
    setpoint : (B,) bool array
        SETPOINT boosters.

    Returns
    -------
    (..., B) array: ``applied``, except a SETPOINT booster takes ``max(applied, outlet)`` (its
    inflow was above the set-point: it passed the inflow on).
    """
    applied = np.asarray(applied, dtype=float)
    outlet = np.asarray(outlet, dtype=float)
    return np.where(setpoint & np.isfinite(outlet), np.maximum(applied, outlet), applied)


def band_arrays(scenario, nodes: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Each node's band.

    Parameters
    ----------
    scenario : Scenario
    nodes : list of str, optional
        Node ids; default the monitored nodes in measurement order. A node that is not
        monitored gets the scenario's default band.

    Returns
    -------
    (low, high) : two (len(nodes),) float arrays, mg/L
    """
    nodes = scenario.monitored_ids if nodes is None else nodes
    mon = set(scenario.monitored_ids)
    bands = [scenario.band_of(n) if n in mon else scenario.band for n in nodes]
    return (np.array([b.low for b in bands], dtype=float),
            np.array([b.high for b in bands], dtype=float))


def in_band(y: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Element-wise ``low <= y <= high`` within :data:`IN_BAND_TOL` (mg/L; ``low``/``high``
    broadcast over the last axis). NaN is out of band."""
    y = np.asarray(y, dtype=float)
    return (y >= low - IN_BAND_TOL) & (y <= high + IN_BAND_TOL)


def window_steps(scenario, dt: float, n_steps: int) -> np.ndarray:
    """The control steps of the evaluation window.

    Parameters
    ----------
    scenario : Scenario
    dt : float
        Control step, s.
    n_steps : int
        Steps there are (0 .. n_steps-1); the run's duration when the scenario has none.

    Returns
    -------
    (W,) int array: every k with start <= k dt <= end, k < n_steps.
    """
    duration = float(scenario.time.duration or (n_steps - 1) * dt)
    start, end = evaluation_window(scenario, duration)
    return np.arange(int(np.ceil(start / dt - 1e-9)), min(int(end / dt) + 1, n_steps))
