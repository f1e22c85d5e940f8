"""The generated scenario's horizon and evaluation window, from the measured delays.

The latest arrival is the longest delay from a held node's best booster to it (s). The
prediction horizon covers 1.25 x that plus 1 h, whole hours in [3 h, 24 h] (12 h on large
networks). The warm-up (evaluation start) is the arrival rounded up to the hour, at least 1 h
and at most half the run: a longer warm-up would leave too little of a short run to judge, so
the note then says how far into the judged window the slowest water arrives and which
``--duration`` judges a whole day after a full warm-up.

The generated YAML writes times as a person does: durations with their unit
(:func:`duration_text`: ``"5 min"``, ``"20h"``) and the evaluation window in clock time
(``"12:00"``, ``"24:00"``), never raw seconds.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.units import clock_hm

DEFAULT_ARRIVAL_S = 6 * 3600.0     # no held pair with a finite delay


def duration_text(seconds: float) -> str:
    """A duration as a scenario file writes it: 300 -> '5 min', 72000 -> '20h', 86400 -> '24h',
    45 -> '45 s'. It reads back to the same seconds (:func:`dwqc_cli.config.units.parse_seconds`).

    Parameters
    ----------
    seconds
        The duration, s (>= 0).

    Returns
    -------
    str
        Whole hours in ``h``, else whole minutes in ``min``, else seconds (``%g``) in ``s``.
    """
    s = float(seconds)
    if s > 0 and s % 3600.0 == 0:
        return f"{int(s // 3600)}h"
    if s > 0 and s % 60.0 == 0:
        return f"{int(s // 60)} min"
    return f"{s:g} s"


def latest_arrival(delay: np.ndarray, best: np.ndarray, monitored: list[str], held) -> float:
    """Longest delay (s) from each held node's best booster (``delay`` (K, M) s, ``best``
    (M,) booster index per monitored node)."""
    lat = [float(delay[int(best[j]), j]) for j, n in enumerate(monitored) if n in held]
    lat = [x for x in lat if np.isfinite(x)]
    return max(lat) if lat else DEFAULT_ARRIVAL_S


def horizon_for(arrival: float, cap: float) -> float:
    """The prediction horizon (s) for the latest arrival, capped at ``cap``."""
    return float(min(cap, max(3 * 3600.0, np.ceil((1.25 * arrival + 3600.0) / 3600.0) * 3600.0)))


def warm_up_s(arrival: float, duration: float) -> tuple[float, float]:
    """(warm-up used, warm-up uncapped) s."""
    full = float(max(3600.0, np.ceil(arrival / 3600.0) * 3600.0))
    return float(min(duration / 2, full)), full


def evaluation_note(warm: float, full: float, duration: float, can_extend: bool = True) -> str:
    """The YAML comment on the evaluation window (``can_extend`` False: the run was shortened
    to the network's hydraulics, so no longer ``--duration`` is suggested)."""
    cap = (f"; capped at half the run: the slowest water arrives {(full - warm) / 3600:.4g} h "
           "into the judged window" if full > warm else "")
    tail = "."
    if duration - warm < 86400.0 - 1e-6:
        judged = f" — only {(duration - warm) / 3600:.4g} h are judged"
        tail = (judged + ": --duration "
                f"{int(np.ceil((full + 86400.0) / 3600.0))}h judges a whole day (a longer run "
                "may place other boosters)." if can_extend else
                judged + " (the network's hydraulics allow no longer run).")
    return (f"Evaluation from {clock_hm(warm)} to the end ({clock_hm(duration)}): the hours "
            f"before are warm-up, the longest time booster water takes to reach a monitored "
            f"node it holds, rounded up to the hour{cap}{tail}")


def clock_units(data: dict) -> dict:
    """A copy of the scenario mapping with its times as a person writes them: durations with
    their unit ("5 min", "20h"), the evaluation window in clock time ("12:00")."""
    data = dict(data)
    data["time"] = {k: duration_text(v) if k in ("duration", "control_step") else v
                    for k, v in data["time"].items()}
    if isinstance(data.get("controller"), dict):
        data["controller"] = {
            k: duration_text(v) if k in ("prediction_horizon", "control_horizon", "head_span")
            and isinstance(v, (int, float)) else v for k, v in data["controller"].items()}
    if isinstance(data.get("evaluation"), dict):
        data["evaluation"] = {k: clock_hm(float(v)) if isinstance(v, (int, float)) else v
                              for k, v in data["evaluation"].items()}
    return data


MIN_HORIZON_S = 7200.0     # shortest look-ahead the generator will cut a horizon to
MIN_DURATION_S = 6 * 3600.0


def hydraulics_stop(scenario, network, needed_s: float) -> float | None:
    """Where EPANET's fault-free hydraulics of ``scenario``'s network stop before ``needed_s``.

    Parameters
    ----------
    scenario : Scenario
        Its quality and demand model apply.
    network : Network
    needed_s : float
        The span a run of the scenario needs hydraulics for (duration + prediction horizon), s.

    Returns
    -------
    float or None
        The time (s) the hydraulics stopped (unbalanced, or ended early); None when they run
        through ``needed_s``.
    """
    from dwqc_cli.errors import PlantError
    from dwqc_cli.plant.hydraulic_run import simulate_hydraulics

    try:
        rec = simulate_hydraulics(network.path, [], duration_s=needed_s,
                                  control_step_s=float(scenario.time.control_step),
                                  scenario=scenario, network=network)
    except PlantError as exc:
        return float(getattr(exc, "at_s", 0.0))
    # EPANET solves the last period at t = needed_s itself; a stop before it (UNBALANCED
    # STOP) ends the run early
    end = float(rec.times[-1]) if rec.times.size else 0.0
    return None if end >= needed_s - 1e-6 else end


def fit_span(duration: float, horizon: float, stop: float, dt: float
             ) -> tuple[float, float, str]:
    """(duration, horizon, what was done) so that duration + horizon <= ``stop`` (s, where the
    hydraulics stop): the horizon is cut first (to at least MIN_HORIZON_S), then the duration
    (to at least MIN_DURATION_S); raises ValueError with the reason when neither fits."""
    room = np.floor((stop - 1.0) / dt) * dt            # whole control steps before the stop
    if room - duration >= MIN_HORIZON_S:
        h = float(room - duration)
        return duration, h, (f"look-ahead cut to {duration_text(h)} (from "
                             f"{duration_text(horizon)}): EPANET's hydraulics of this network "
                             f"stop at {stop / 3600:.1f} h")
    h = np.floor(min(horizon, max(MIN_HORIZON_S, room / 3)) / dt) * dt
    d = float(room - h)
    if d >= MIN_DURATION_S:
        return d, float(h), (f"run shortened to {duration_text(d)} and look-ahead to "
                             f"{duration_text(h)}, so that the run plus its look-ahead end "
                             f"before EPANET's hydraulics of this network stop at "
                             f"{stop / 3600:.1f} h (a longer --duration cannot help)")
    raise ValueError(f"EPANET's hydraulics of this network stop at {stop / 3600:.1f} h: too "
                     f"short for a {duration_text(MIN_DURATION_S)} run with a "
                     f"{duration_text(MIN_HORIZON_S)} look-ahead")
