"""Key performance indicators of a run, over its evaluation window, on the plant's true values."""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.bands import band_arrays, in_band
from dwqc_cli.config.checks import evaluation_window


def safety_zone_range(value) -> tuple[float, float]:
    """(smallest, largest) safety zone in mg/L of kpis.json's ``safety_zone_mg_L`` (a number in
    files of older runs, per node now)."""
    if isinstance(value, dict):
        vals = [float(v) for v in value.values()] or [0.0]
        return min(vals), max(vals)
    v = float(value or 0.0)
    return v, v


def safety_zone_text(value) -> str:
    """'±0.03 mg/L', or '±0.012-0.030 mg/L per node' when the nodes differ."""
    lo, hi = safety_zone_range(value)
    return f"±{hi:g} mg/L" if abs(hi - lo) < 1e-12 else f"±{lo:.3f}-{hi:.3f} mg/L per node"


def _solver_block(stats: dict, step_seconds: np.ndarray) -> dict:
    ms = np.asarray(stats.get("solve_ms", []), dtype=float)
    block = {
        "steps": int(ms.size),
        "median_ms": float(np.median(ms)) if ms.size else None,
        "p95_ms": float(np.percentile(ms, 95)) if ms.size else None,
        "max_ms": float(ms.max()) if ms.size else None,
        "mean_iterations": (float(np.mean(stats["iterations"])) if stats.get("iterations")
                            else None),
        "infeasible_steps": int(stats.get("infeasible_steps", 0)),
        # the whole controller step (estimation, every agent's QP update and solve, exchange),
        # of which the solves above are a part
        "controller_step_median_ms": float(np.median(step_seconds) * 1e3) if step_seconds.size else None,
        "controller_step_p95_ms": (float(np.percentile(step_seconds, 95) * 1e3)
                                   if step_seconds.size else None),
        "controller_total_s": float(np.sum(step_seconds)) if step_seconds.size else None,
    }
    for k, v in stats.items():
        if k not in ("solve_ms", "iterations", "infeasible_steps") and k not in block:
            block[k] = v
    return block


def challenge_metrics(chlorine: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      injection: np.ndarray, injected_kg: float | None = None) -> dict:
    """The four scores of the IJCAI-25 drinking-water chlorination challenge (WaterFutures,
    CY-DBP), on dwqc's tables: ``chlorine`` (T, N) mg/L at the scored nodes over the scored
    steps, ``lo``/``hi`` (N,) their band, ``injection`` (K, B) every booster's value per control
    step (mg/L; MASS mg/min).

    * cost of control: the raw sum of the injections (sum over boosters and steps, the
      challenge's unit-free total) and, where given, the chlorine mass in kg;
    * control smoothness: max over boosters of the mean |u(k+1) - u(k)|, mg/L per step;
    * bound violations: mean violation magnitude max(lo - y, 0) + max(y - hi, 0) over
      node-steps, mg/L;
    * fairness: max minus min over nodes of each node's mean violation, mg/L."""
    y = np.asarray(chlorine, float)
    u = np.asarray(injection, float)
    viol = np.maximum(lo - y, 0.0) + np.maximum(y - hi, 0.0)
    per_node = np.nanmean(viol, axis=0) if y.size else np.zeros(0)
    du = np.abs(np.diff(u, axis=0)) if len(u) > 1 else np.zeros((0, u.shape[1] if u.ndim > 1 else 0))
    return {
        "cost_injection_sum": float(np.nansum(u)),
        "cost_chlorine_kg": None if injected_kg is None else float(injected_kg),
        "smoothness_mg_L_per_step": float(np.nanmax(np.nanmean(du, axis=0))) if du.size else 0.0,
        "bound_violation_mg_L": float(np.nanmean(viol)) if viol.size else None,
        "fairness_mg_L": float(per_node.max() - per_node.min()) if per_node.size else None,
        "units": {"cost_injection_sum": "sum of booster values over control steps (mg/L; MASS "
                  "mg/min), whole run", "cost_chlorine_kg": "kg, whole run",
                  "smoothness_mg_L_per_step": "mg/L per control step, whole run",
                  "bound_violation_mg_L": "mg/L per monitored node-step, evaluation window, each "
                  "node's band", "fairness_mg_L": "mg/L, evaluation window"},
    }


def _in_window(record) -> np.ndarray:
    """Which of the record's samples lie in the evaluation window (start <= t <= end), as
    :func:`compute_kpis` counts them."""
    sc, t = record.scenario, record.times
    duration = float(t[-1]) if t.size else 0.0
    start, end = evaluation_window(sc, float(sc.time.duration or duration))
    return (t >= start - 1e-9) & (t <= end + 1e-9)


def compute_kpis(record) -> dict:
    """``kpis.json`` content. Shares count control steps with start <= t <= end; the tightened
    band of node n is [low + eps_n, high - eps_n] with eps_n = ``record.safety_zone[n]`` (mg/L),
    the values the controller used (:func:`dwqc_cli.control.resolve_safety_zone`)."""
    sc = record.scenario
    t = record.times
    duration = float(t[-1]) if t.size else 0.0
    start, end = evaluation_window(sc, float(sc.time.duration or duration))
    win = (t >= start - 1e-9) & (t <= end + 1e-9)
    y = record.chlorine[win]
    mon = sc.monitored_ids
    lo, hi = band_arrays(sc)
    sz = np.array([float(record.safety_zone[n]) for n in mon])
    inside = in_band(y, lo, hi)
    tight = in_band(y, lo + sz, hi - sz)
    u = record.injection
    du = np.abs(np.diff(u, axis=0)) if len(u) > 1 else np.zeros((0, u.shape[1]))
    below = (y < lo).mean(axis=0) if y.size else np.zeros(len(mon))
    above = (y > hi).mean(axis=0) if y.size else np.zeros(len(mon))
    return {
        "scenario": sc.name,
        "controller": sc.controller.type,
        "evaluation_window_h": [start / 3600.0, end / 3600.0],
        "steps_in_window": int(win.sum()),
        "band_mg_L": {n: [float(a), float(b)] for n, a, b in zip(mon, lo, hi)},
        "in_band_fraction": {n: float(v) for n, v in zip(mon, inside.mean(axis=0))} if y.size else {},
        "in_band_fraction_overall": float(inside.mean()) if y.size else None,
        "below_band_fraction": {n: float(v) for n, v in zip(mon, below)},
        "above_band_fraction": {n: float(v) for n, v in zip(mon, above)},
        "safety_zone_mg_L": {n: float(v) for n, v in zip(mon, sz)},
        "tightened_band_fraction_overall": float(tight.mean()) if y.size else None,
        "chlorine_mg_L": {
            n: {"min": float(np.nanmin(y[:, k])), "max": float(np.nanmax(y[:, k])),
                "mean": float(np.nanmean(y[:, k]))} for k, n in enumerate(mon)} if y.size else {},
        "chlorine_injected_kg": float(np.sum(record.injected_kg)),
        "chlorine_injected_kg_per_booster": {b: float(v) for b, v in
                                             zip(sc.booster_ids, record.injected_kg)},
        "max_injection_step_mg_L": float(np.nanmax(du)) if du.size else 0.0,
        # the same over the evaluation window (steps ending in it): start-up transients excluded
        "max_injection_step_in_window_mg_L": (float(np.nanmax(du[win[1:]]))
                                              if du.size and win[1:].any() else 0.0),
        "fault_events": [{"time_s": float(tt), "time_h": float(tt) / 3600.0, "fault": f, "event": e}
                         for tt, f, e in record.fault_events],
        "plant_warnings": len(record.warnings),
        "challenge_metrics": challenge_metrics(y, lo, hi, u[:-1] if len(u) > 1 else u,
                                               float(np.sum(record.injected_kg))),
        "solver": _solver_block(record.controller_stats, record.step_seconds),
    }


def in_band_by_step(record, n_steps: int) -> np.ndarray:
    """(n_steps, n_monitored) bool: the run held the node in band at that control step (its
    true chlorine; steps the record does not reach are False)."""
    sc, t = record.scenario, record.times
    mon = sc.monitored_ids
    out = np.zeros((n_steps, len(mon)), dtype=bool)
    if not t.size:
        return out
    k = np.round(t / float(sc.time.control_step)).astype(int)
    ok = (k >= 0) & (k < n_steps)
    lo, hi = band_arrays(sc)
    y = record.chlorine[ok]
    out[k[ok]] = in_band(y, lo, hi)
    return out


def in_band_where_attainable(record, attainable: np.ndarray) -> dict:
    """In-band shares over the evaluation window's node-steps where the band was within the
    boosters' reach (``attainable`` (n_steps, n_monitored) bool, by control step:
    :class:`dwqc_cli.planning.service.Serviceability`): overall, per node, and the share
    of node-steps that were attainable."""
    sc, t = record.scenario, record.times
    win = _in_window(record)
    dt = float(sc.time.control_step)
    k = np.clip(np.round(t[win] / dt).astype(int), 0, attainable.shape[0] - 1)
    ok = attainable[k]
    y = record.chlorine[win]
    mon = sc.monitored_ids
    lo, hi = band_arrays(sc)
    inside = in_band(y, lo, hi)
    per = {n: (float(inside[ok[:, j], j].mean()) if ok[:, j].any() else None)
           for j, n in enumerate(mon)}
    return {"in_band_fraction_where_attainable": float(inside[ok].mean()) if ok.any() else None,
            "in_band_fraction_where_attainable_per_node": per,
            "attainable_fraction": float(ok.mean()) if ok.size else None}
