"""Which monitored nodes the boosters can serve, and why not (checked before the loop).

A monitored node is *unserved* when, in the normal state,

* ``unreachable`` — no booster controls it (the partition's forward-tracking analysis: no
  booster's chlorine reaches it with enough impact, e.g. it is fed by a source upstream of
  every booster, or masked by a SETPOINT source);
* ``delay past horizon`` — every booster that controls it reaches it only after the MPC's
  prediction horizon (its moves cannot be seen by the controller);
* ``band unattainable within bounds`` — at most of the evaluation window, even every booster
  that reaches it at its upper bound keeps it below the band, or every booster at its lower
  bound leaves it above (the network's own chlorine already exceeds the band: boosters only
  add chlorine). Judged on the identified model: y = free response + gain x u, constant u.

The controller still does its best for such nodes (they stay in its QP where it has them);
kpis.json lists them under ``unserved_nodes`` with the reason and the numbers, and the CLI
prints them as warnings, so a user learns what cannot be served and why instead of reading a
low in-band share. Units: mg/L; delays in control steps and hours.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.checks import evaluation_window

UNATTAINABLE_SHARE = 0.5   # share of the window the band is out of reach for "unattainable"


def _gain_and_delay(model, row: int, cols: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per output step: the summed gain (mg/L per mg/L) of the boosters ``cols`` on output
    ``row`` (n_steps, len(cols)), and each booster's smallest delay (control steps, or a
    huge number when it never reaches)."""
    t = model.terms
    gain = np.zeros((model.n_steps, len(cols)))
    dmin = np.full(len(cols), np.iinfo(np.int64).max)
    for c, b in enumerate(cols):
        sel = (t.row == row) & (t.b == b) & (np.abs(t.nominal) > 1e-6)
        if sel.any():
            np.add.at(gain[:, c], np.minimum(t.k[sel], model.n_steps - 1), t.nominal[sel])
            dmin[c] = int(t.d[sel].min())
    return gain, dmin


def unserved_nodes(scenario, model, controls: dict[str, list[str]], horizon_steps: int) -> list[dict]:
    """The monitored nodes the boosters cannot serve in the normal state (see the module
    docstring): one record per node with ``kind`` ('normal_state'), ``node``, ``reason`` (one
    of the three), ``detail`` (a sentence with the numbers) and the numbers themselves."""
    dt = float(model.control_step_s)
    duration = float(scenario.time.duration or (model.n_steps - 1) * dt)
    start, end = evaluation_window(scenario, duration)
    win = np.arange(int(np.ceil(start / dt - 1e-9)), min(int(end / dt) + 1, model.n_steps))
    bmap = {b.node: b for b in scenario.boosters}
    out = []
    for n in scenario.monitored_ids:
        band = scenario.band_of(n)
        ctl = [b for b in scenario.booster_ids if n in controls.get(b, []) and b in model.boosters]
        if not ctl or n not in model.nodes:
            out.append({"kind": "normal_state", "node": n, "reason": "unreachable",
                        "detail": f"no booster controls node {n} in the normal state (partition)"})
            continue
        row = model.nodes.index(n)
        cols = [model.boosters.index(b) for b in ctl]
        gain, dmin = _gain_and_delay(model, row, cols)
        if int(dmin.min()) > horizon_steps:
            h = float(dmin.min()) * dt / 3600.0
            out.append({"kind": "normal_state", "node": n, "reason": "delay past horizon", "delay_h": h,
                        "horizon_h": horizon_steps * dt / 3600.0,
                        "detail": f"node {n}: the nearest booster ({ctl[int(np.argmin(dmin))]}) "
                                  f"reaches it after {h:.1f} h, beyond the {horizon_steps * dt / 3600:.1f} h "
                                  "prediction horizon"})
            continue
        if not win.size:
            continue
        u_lo = np.array([bmap[b].u_min for b in ctl])
        u_hi = np.array([bmap[b].u_max for b in ctl])
        free = model.free[win, row]
        g = gain[win]
        y_max = free + g @ u_hi
        y_min = free + g @ u_lo
        low_share = float(np.mean(y_max < band.low))
        high_share = float(np.mean(y_min > band.high))
        if low_share >= UNATTAINABLE_SHARE:
            out.append({"kind": "normal_state", "node": n, "reason": "band unattainable within bounds", "side": "below",
                        "share_of_window": low_share, "best_mg_L": float(np.median(y_max)),
                        "detail": f"node {n}: with booster(s) {', '.join(ctl)} at their upper bounds "
                                  f"it reaches only {np.median(y_max):.3f} mg/L (median) against a "
                                  f"low of {band.low:g} mg/L for {low_share:.0%} of the window"})
        elif high_share >= UNATTAINABLE_SHARE:
            out.append({"kind": "normal_state", "node": n, "reason": "band unattainable within bounds", "side": "above",
                        "share_of_window": high_share, "best_mg_L": float(np.median(y_min)),
                        "detail": f"node {n}: even with booster(s) {', '.join(ctl)} at their lower "
                                  f"bounds it holds {np.median(y_min):.3f} mg/L (median) against a "
                                  f"high of {band.high:g} mg/L for {high_share:.0%} of the window "
                                  "(the network's own chlorine; boosters only add)"})
    return out
