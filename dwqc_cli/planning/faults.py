"""A candidate plan's record under the scenario's declared plant faults, whenever they come.

The plan is made before the run, on the nominal plant (:mod:`.replay`). A scenario that
declares a plant fault (a pipe break or leak, a valve or pump fault) says that fault may come,
not when: in operation nobody knows the start. The fault may nonetheless decide which plan is
the better one: a schedule that puts a far node at the band's lower edge loses it when a break
stops that node's water for hours (the water then stands and decays; no booster reaches it in
time), where a schedule with more chlorine in that water does not. So each candidate schedule
is also played with each declared plant fault, with its own duration, starting every
:data:`FAULT_EVERY_S` over the evaluation window (the scenario's own start is not used), and
its record there at the worst start counts beside its fault-free one
(:func:`dwqc_cli.planning.replay.plant_reach`); :func:`fault_deficits` says how far out of band
the faults put each node, which the plan's LP is given as room. Rationale and measurements:
docs/planning.md.
"""

from __future__ import annotations

import numpy as np

FAULT_EVERY_S = 2 * 3600.0     # a declared fault replayed starting every 2 h of the window


def declared_plant_faults(scenario) -> tuple:
    """The scenario's plant faults (those that change hydraulics, not sensors or boosters),
    as declared: what the plan is also played under."""
    from dwqc_cli.config.models import PLANT_FAULTS
    return tuple(f for f in scenario.faults if f.type in PLANT_FAULTS)


def fault_key(faults) -> list:
    """What of ``faults`` a plan depends on (for cache keys): each fault without its timing,
    and its duration in s (None: until the end)."""
    return [{**f.model_dump(mode="json", exclude={"start", "end"}),
             "duration_s": None if f.end is None else float(f.end - f.start)} for f in faults]


def fault_variants(scenario, faults, dt: float, win: np.ndarray) -> list:
    """The scenario once per (declared fault, start): that fault alone, with its declared
    duration, starting every :data:`FAULT_EVERY_S` from the evaluation window's start while it
    still ends inside the window (at least once, at the window's start; a fault without an end
    while it starts inside the window). Faults declared together are replayed one at a time,
    and :func:`held_under_faults` takes the worst of every (fault, start).

    Parameters
    ----------
    scenario : Scenario
        The nominal scenario (no plant faults of its own).
    faults : sequence of plant faults
        :func:`declared_plant_faults` of the scenario as the user wrote it.
    dt : float
        Control step, s.
    win : array of int
        The evaluation window's control steps.

    Returns
    -------
    list of Scenario
    """
    if not faults or win.size == 0:
        return []
    w0, w1 = float(win[0]) * dt, float(win[-1] + 1) * dt
    out = []
    for f in faults:
        dur = None if f.end is None else float(f.end - f.start)
        last = w1 - (dur if dur is not None else dt)
        starts = np.arange(w0, max(last, w0) + 1e-6, FAULT_EVERY_S)
        for s in starts:
            s = float(np.round(s / dt) * dt)
            moved = f.model_copy(update={"start": s, "end": None if dur is None else s + dur})
            out.append(scenario.model_copy(update={"faults": [*scenario.faults, moved]}))
    return out


def _played(variants, network, schedule: np.ndarray):
    """Yield the chlorine (K+1, M) at the monitored nodes, mg/L, of ``schedule`` played on each
    variant EPANET runs through (a fault at an hour the network does not balance with it is
    left out: one of hydraulics, so for every schedule alike)."""
    from dwqc_cli.errors import NetworkError, PlantError
    from dwqc_cli.plant.responses import run_schedule
    for v in variants:
        try:
            yield np.asarray(run_schedule(v, network, schedule).chlorine, float)
        except (PlantError, NetworkError):
            continue


def held_under_faults(variants, network, schedule: np.ndarray, held_of,
                      floor: float = -np.inf) -> float:
    """The fewest node-steps of the window in band when ``schedule`` is played on each
    variant: the fault at its worst start for that schedule.

    Parameters
    ----------
    variants : list of Scenario
        :func:`fault_variants`.
    network : Network
    schedule : (K, B) array
        Booster values per control step, scenario booster order, mg/L (MASS mg/min).
    held_of : callable
        ``held_of(y)`` -> node-steps of the window in band for a run's chlorine ``y`` (K+1, M)
        at the monitored nodes, mg/L.
    floor : float, optional
        Stop as soon as the fewest falls below it (the caller's candidate can no longer win):
        the value returned is then the fewest so far, at least the true one.

    Returns
    -------
    float
        The fewest over the variants EPANET runs through (0.0 without any): a variant EPANET
        cannot run (a fault at an hour the network does not balance with it) is left out; it
        is one of hydraulics, so left out for every candidate alike.
    """
    fewest = None
    for y in _played(variants, network, schedule):
        held = float(held_of(y))
        fewest = held if fewest is None else min(fewest, held)
        if fewest < floor:
            break
    return fewest if fewest is not None else 0.0


def fault_deficits(variants, network, schedule: np.ndarray, band: tuple, win: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """How far below and above the band ``schedule`` leaves each monitored node under the
    declared faults: the most over the variants (those EPANET runs through) and the window.

    Parameters
    ----------
    variants, network, schedule
        As :func:`held_under_faults`.
    band : (lo, hi) arrays (M,), mg/L
    win : array of int
        The evaluation window's control steps.

    Returns
    -------
    (below, above) : arrays (M,), mg/L, >= 0
        ``lo - y`` and ``y - hi`` at their largest (0 where the node stays in band).
    """
    lo, hi = (np.asarray(b, float) for b in band)
    below, above = np.zeros(lo.size), np.zeros(lo.size)
    for y in _played(variants, network, schedule):
        w = win[win < y.shape[0]]
        if w.size:                          # (a node without readings adds nothing)
            yw = y[w]
            below = np.fmax(below, np.max(np.where(np.isnan(yw), -np.inf, lo - yw), axis=0))
            above = np.fmax(above, np.max(np.where(np.isnan(yw), -np.inf, yw - hi), axis=0))
    return np.maximum(below, 0.0), np.maximum(above, 0.0)
