"""Which monitored nodes the boosters can serve, and why not (checked before the loop).

A monitored node is *unserved* when, in the normal state,

* ``unreachable`` — no booster controls it (the partition's forward-tracking analysis: no
  booster's chlorine reaches it with enough impact, e.g. it is fed by a source upstream of
  every booster, or masked by a SETPOINT source);
* ``not identified`` — a booster reaches it (partition) but the identified model has no
  response of it to that booster (so no controller can use it);
* ``delay past horizon`` — every booster that controls it reaches it only after the MPC's
  prediction horizon (its moves cannot be seen by the controller);
* ``band unattainable within bounds`` — at most of the evaluation window, even every booster
  that reaches it at its upper bound keeps it below the band, or every booster at its lower
  bound leaves it above (the network's own chlorine already exceeds the band: boosters only
  add chlorine); ``band unattainable part of the time`` — the same for some hours only (e.g.
  while the flows that carry a booster's water to it reverse), with the hours. Judged on the
  identified model: y = free response + gain x u, constant u;
* ``band unattainable jointly`` (``... part of the time``) — within reach on its own, but no
  schedule of the boosters within their bounds holds it in band *together with* the other
  monitored nodes (a booster that must dose high for a far node over-doses a near one, or
  raises a SETPOINT booster's inflow above a nearby node's high): the best joint schedule on the
  identified model, the future known (:mod:`.lp`), leaves it out of band there;
* checked on the plant (with the network, :mod:`.replay`): the joint LP's schedule, the
  same corrected by what EPANET showed it missed, and the boosters at their initial values are
  played in EPANET, and the node-steps the best of them holds are the ones within joint reach.
  A node-step the model claims that none of this shows is ``band not shown reachable`` (the
  LP's own schedule, replayed, leaves it out of band: the model misses the plant there, by the
  error given, e.g. a SETPOINT booster passing a higher inflow on) or ``band unattainable
  jointly`` (the LP's replay holds it, but that schedule holds fewer node-steps in all).
  Node-steps the shown schedule holds are never called out of reach, whatever the model says.

Besides the records, :class:`Serviceability` gives the per-step mask of where the band is
within reach; kpis.json reports the in-band share over those node-steps too
(``in_band_fraction_where_attainable``): what the controller achieved where it could.

The controller still does its best for such nodes (they stay in its QP where it has them);
kpis.json lists them under ``unserved_nodes`` with the reason and the numbers, and the CLI
prints them as warnings, so a user learns what cannot be served and why instead of reading a
low in-band share. Units: mg/L; delays in control steps and hours.
"""

from __future__ import annotations

import numpy as np

from dataclasses import dataclass

from dwqc_cli.config.bands import window_steps as _window_steps

UNATTAINABLE_SHARE = 0.5   # share of the window the band is out of reach for "unattainable"
PART_MIN_STEPS = 3         # control steps out of reach that make "part of the time"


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


@dataclass(frozen=True)
class Serviceability:
    """What the boosters can do for each monitored node in the normal state.

    ``records``: one per node that cannot be served (always or for part of the evaluation
    window), with ``kind`` ('normal_state'), ``node``, ``reason``, ``detail`` (a sentence with the
    numbers) and the numbers; ``attainable`` (n_steps, n_monitored) bool: at output step k the
    band is within reach of the node's boosters per the identified model (for a node no booster
    serves: its own chlorine is in the band)."""

    records: list
    attainable: np.ndarray
    joint: object = None      # planning.lp.JointReach (None: not checked)
    plant: object = None      # planning.replay.PlantReach (None: not checked on the plant)
    plant_note: str = ""      # why the plant check failed, when it did


def _mask_of(spans: list, steps: np.ndarray, dt: float) -> np.ndarray:
    """The inverse of :func:`_spans`: True at the samples ``steps`` inside one of ``spans``
    ([from_h, to_h], to_h excluded but for a span ending at the last sample)."""
    h = np.asarray(steps, float) * dt / 3600.0
    last = h[-1] if h.size else 0.0
    on = np.zeros(h.shape, dtype=bool)
    for a, b in spans:
        on |= (h >= a - 1e-9) & ((h < b - 1e-9) | ((b >= last - 1e-9) & (h <= b + 1e-9)))
    return on


def _spans(mask: np.ndarray, steps: np.ndarray, dt: float) -> list[list[float]]:
    """[from_h, to_h] of the runs of True in ``mask`` over the samples ``steps`` (a run ends
    at the first sample after it; one still on at the window's last sample ends there, the
    run's end, never past it)."""
    out, start = [], None
    for k, on in zip(steps, mask):
        if on and start is None:
            start = k
        if not on and start is not None:
            out.append([float(start * dt / 3600.0), float(k * dt / 3600.0)])
            start = None
    if start is not None:
        out.append([float(start * dt / 3600.0), float(steps[-1] * dt / 3600.0)])
    return out


def serviceability(scenario, model, controls: dict[str, list[str]], horizon_steps: int,
                   joint_check: bool = True, cache_dir=None, network=None,
                   plant_cache_dir=None, disconnected=(), faults=()) -> Serviceability:
    """Which monitored nodes the boosters can serve, and why not (module docstring).

    Parameters
    ----------
    scenario, model : the scenario and the normal state's identified model.
    controls : booster id -> the monitored nodes it controls (the partition, normal state).
    horizon_steps : the MPC's prediction horizon in control steps ("delay past horizon").
    joint_check : also the joint question (:mod:`.lp`; LP cached under ``cache_dir``).
    network : check that on the plant (:mod:`.replay`, cached under ``plant_cache_dir``;
        judged under the declared plant ``faults`` too, :func:`.replay.plant_reach`).
    disconnected : node ids the partition found cut off from every reservoir and tank.

    Returns
    -------
    Serviceability : records of the nodes not served, mask of where the band is in reach."""
    cut = set(disconnected or ())
    dt = float(model.control_step_s)
    win = _window_steps(scenario, dt, model.n_steps)
    bmap = {b.node: b for b in scenario.boosters}
    mon = scenario.monitored_ids
    attainable = np.ones((model.n_steps, len(mon)), dtype=bool)
    out, bounds = [], {}
    for j, n in enumerate(mon):
        band = scenario.band_of(n)
        reaching = [b for b in scenario.booster_ids if n in controls.get(b, [])]
        ctl = [b for b in reaching if b in model.boosters]
        row = model.nodes.index(n) if n in model.nodes else None
        own = (model.free[:, row] if row is not None else None)
        if not ctl or row is None:
            if own is not None:
                attainable[:, j] = (own >= band.low) & (own <= band.high)
            if reaching:     # the partition's boosters reach it; the model has no row for them
                out.append({"kind": "normal_state", "node": n, "reason": "not identified",
                            "detail": f"booster(s) {', '.join(reaching)} reach node {n} "
                                      "(partition) but the identified model has no response "
                                      "of it to them"})
                continue
            out.append({"kind": "normal_state", "node": n, "reason": "unreachable",
                        "detail": (f"node {n} is cut off from every reservoir and tank in the "
                                   "normal state (closed links): no water, so no chlorine, "
                                   "reaches it" if n in cut else
                                   f"no booster controls node {n} in the normal state "
                                   "(partition)")})
            continue
        _, dmin = _gain_and_delay(model, row, [model.boosters.index(b) for b in ctl])
        if int(dmin.min()) > horizon_steps:
            attainable[:, j] = (own >= band.low) & (own <= band.high)
            h = float(dmin.min()) * dt / 3600.0
            out.append({"kind": "normal_state", "node": n, "reason": "delay past horizon",
                        "delay_h": h, "horizon_h": horizon_steps * dt / 3600.0,
                        "detail": f"node {n}: the nearest booster ({ctl[int(np.argmin(dmin))]}) "
                                  f"reaches it after {h:.1f} h, beyond the "
                                  f"{horizon_steps * dt / 3600:.1f} h prediction horizon"})
            continue
        # reach with every booster (not only those that control the node) at its bounds
        every = [b for b in scenario.booster_ids if b in model.boosters]
        g_all, _ = _gain_and_delay(model, row, [model.boosters.index(b) for b in every])
        y_max = own + g_all @ np.array([bmap[b].u_max for b in every])
        y_min = own + g_all @ np.array([bmap[b].u_min for b in every])
        attainable[:, j] = ~((y_max < band.low) | (y_min > band.high))
        bounds[j] = (n, ctl, band, y_max, y_min)
        out.append(j)                       # its record (if any) once the mask is known
    joint, plant, note = (_joint_checks(scenario, model, network, cache_dir, plant_cache_dir,
                                        faults) if joint_check and win.size else (None, None, ""))
    out = [_bounds_record(bounds[r], None if plant is None else plant.held[:, r], win, dt)
           if isinstance(r, int) else r for r in out]
    out = [r for r in out if r is not None]
    if joint is not None and joint.solved:
        shown = plant.held if plant is not None else np.zeros_like(attainable)
        out += _joint_records(scenario, controls, attainable, joint.ok | shown, win, dt)
        if plant is not None:
            out += _plant_records(scenario, attainable & joint.ok & ~shown, plant, win, dt)
            attainable = shown.copy()
        else:
            attainable = attainable & joint.ok
    return Serviceability(records=out, attainable=attainable, joint=joint, plant=plant,
                          plant_note=note)


def _joint_checks(scenario, model, network, cache_dir, plant_cache_dir, faults=()):
    """(joint reach on the model, the same checked on the plant or None, why not): see
    :func:`serviceability`."""
    from dwqc_cli.planning.lp import joint_reach
    from dwqc_cli.planning.replay import plant_reach
    from dwqc_cli.errors import NetworkError, PlantError
    joint = joint_reach(scenario, model, cache_dir=cache_dir)
    if not joint.solved or network is None:
        return joint, None, ""
    try:
        return joint, plant_reach(scenario, network, model, joint, cache_dir=plant_cache_dir,
                                  faults=faults), ""
    except (PlantError, NetworkError) as exc:            # the model's claim stands, said so
        return joint, None, f"joint reach not checked on the plant: {exc.one_line()}"


def _bounds_record(b, held, win, dt) -> dict | None:
    """:func:`_unattainable` for a node judged on the boosters' bounds, ``b`` = (node,
    boosters, band, y_max, y_min); node-steps ``held`` (bool per step, or None) by a schedule
    shown on the plant are not counted out of reach."""
    n, ctl, band, y_max, y_min = b
    below, above = y_max < band.low, y_min > band.high
    if held is not None:
        below, above = below & ~held, above & ~held
    if not win.size:
        return None
    return _unattainable(n, ctl, band, below[win], above[win], y_max[win], y_min[win], win, dt)


def confirmed_by_runs(scenario, service: Serviceability, achieved: np.ndarray, dt: float
                      ) -> Serviceability:
    """``service`` checked against what EPANET runs of the plant did: a node-step some run held
    in band (``achieved`` (n_steps, n_monitored) bool: the closed loop, the uncontrolled
    plant) was within reach, whatever the model said. The attainable mask takes those
    node-steps in; a record whose out-of-reach steps a run held in band (all but fewer than
    ``PART_MIN_STEPS``) is dropped, otherwise its share and hours are recounted and it says
    how many steps the runs contradicted. Structural records (unreachable, delay past
    horizon) stay. The model's claims are only as good as the model: this keeps them honest
    where a misfit would claim too much."""
    if not service.records and service.attainable.all():
        return service
    n = min(service.attainable.shape[0], achieved.shape[0])
    att = service.attainable.copy()
    att[:n] |= achieved[:n]
    win = _window_steps(scenario, dt, att.shape[0])
    mon = scenario.monitored_ids
    out = []
    for r in service.records:
        if r.get("reason") in ("unreachable", "not identified", "delay past horizon") or r["node"] not in mon:
            out.append(r)
            continue
        j = mon.index(r["node"])
        # the record's own steps (a node can have two records: out of reach alone at some
        # steps, jointly at others), less those a run held
        off_before = (_mask_of(r["hours"], win, dt) if r.get("hours")
                      else ~service.attainable[win, j])
        off = off_before & ~att[win, j]
        if off.sum() < PART_MIN_STEPS:
            continue
        held = int((off_before & ~off).sum())
        if held:
            r = {**r, "share_of_window": float(off.mean()), "hours": _spans(off, win, dt),
                 "held_by_a_run_steps": held,
                 "detail": r["detail"] + f"; EPANET runs held it in band at {held} of those "
                           "control steps (counted as within reach)"}
        out.append(r)
    return Serviceability(records=out, attainable=att, joint=service.joint,
                          plant=service.plant, plant_note=service.plant_note)


def _joint_records(scenario, controls: dict, alone: np.ndarray, joint: np.ndarray,
                   win: np.ndarray, dt: float) -> list[dict]:
    """Records of the nodes within reach on their own but not together with the others
    (``alone`` True, ``joint`` False) at ``PART_MIN_STEPS`` or more steps of the window."""
    out = []
    mon = scenario.monitored_ids
    for j, n in enumerate(mon):
        off = alone[win, j] & ~joint[win, j]
        if off.sum() < PART_MIN_STEPS:
            continue
        mine = {b for b, v in controls.items() if n in v}
        rivals = [m for i, m in enumerate(mon) if i != j and mine & {b for b, v in controls.items()
                                                                    if m in v}]
        spans = _spans(off, win, dt)
        when = ", ".join(f"{a:.1f}-{b:.1f} h" for a, b in spans[:4]) + (
            " ..." if len(spans) > 4 else "")
        share = float(off.mean())
        out.append({
            "kind": "normal_state", "node": n, "share_of_window": share, "hours": spans,
            "reason": ("band unattainable jointly" if share >= UNATTAINABLE_SHARE
                       else "band unattainable jointly part of the time"),
            "shares_boosters_with": rivals,
            "detail": f"node {n}: within the boosters' reach on its own, but no schedule of "
                      f"booster(s) {', '.join(sorted(mine)) or '-'} within their bounds holds it "
                      f"in band together with the other monitored nodes"
                      f"{' (' + ', '.join(rivals[:6]) + ')' if rivals else ''} at {when} "
                      f"({share:.0%} of the window; best joint schedule on the identified model, "
                      "the future known, every SETPOINT booster at or above its inflow)"})
    return out


def _unattainable(n, ctl, band, below, above, y_max, y_min, win, dt) -> dict | None:
    """The record of a node whose band is out of reach for all (>= ``UNATTAINABLE_SHARE``) or
    part (``PART_MIN_STEPS`` steps or more) of the window, else None."""
    low_share, high_share = float(np.mean(below)), float(np.mean(above))
    if low_share >= UNATTAINABLE_SHARE:
        return {"kind": "normal_state", "node": n, "reason": "band unattainable within bounds",
                "side": "below", "share_of_window": low_share, "best_mg_L": float(np.median(y_max)),
                "detail": f"node {n}: with booster(s) {', '.join(ctl)} at their upper bounds "
                          f"it reaches only {np.median(y_max):.3f} mg/L (median) against a "
                          f"low of {band.low:g} mg/L for {low_share:.0%} of the window"}
    if high_share >= UNATTAINABLE_SHARE:
        return {"kind": "normal_state", "node": n, "reason": "band unattainable within bounds",
                "side": "above", "share_of_window": high_share, "best_mg_L": float(np.median(y_min)),
                "detail": f"node {n}: even with booster(s) {', '.join(ctl)} at their lower "
                          f"bounds it holds {np.median(y_min):.3f} mg/L (median) against a "
                          f"high of {band.high:g} mg/L for {high_share:.0%} of the window "
                          "(the network's own chlorine; boosters only add)"}
    off = below | above
    if off.sum() < PART_MIN_STEPS:
        return None
    spans = _spans(off, win, dt)
    when = ", ".join(f"{a:.1f}-{b:.1f} h" for a, b in spans[:4]) + (" ..." if len(spans) > 4 else "")
    side = "below" if below.sum() >= above.sum() else "above"
    return {"kind": "normal_state", "node": n, "reason": "band unattainable part of the time",
            "side": side, "share_of_window": float(off.mean()), "hours": spans,
            "detail": f"node {n}: the band is out of reach of booster(s) {', '.join(ctl)} within "
                      f"their bounds at {when} ({off.mean():.0%} of the window: "
                      f"{'their water does not reach it then, or too little' if side == 'below' else 'its own chlorine is above the band'})"}


def _plant_records(scenario, claimed: np.ndarray, plant, win: np.ndarray,
                  dt: float) -> list[dict]:
    """Records of the node-steps the model calls within joint reach (``claimed``: within reach
    alone and in band in the joint LP) that the best joint schedule shown does not hold, at
    ``PART_MIN_STEPS`` or more steps of the window per node and reason: ``band not shown
    reachable`` (the LP's own schedule, replayed in EPANET, leaves them out of band: the model
    misses the plant there, by the error given) and ``band unattainable jointly`` (the LP's
    replay holds them, but that schedule holds fewer node-steps in all than the best one)."""
    from dwqc_cli.planning.replay import CONSTANT, LP
    out = []
    best = plant.counts.get(plant.chosen, 0)
    lp_n = max(v for k, v in plant.counts.items() if k != CONSTANT)
    for j, n in enumerate(scenario.monitored_ids):
        off = claimed[win, j]
        missed = off & ~plant.lp_held[win, j]
        traded = off & plant.lp_held[win, j]
        for mask, kind in ((missed, "miss"), (traded, "trade")):
            if mask.sum() < PART_MIN_STEPS:
                continue
            spans = _spans(mask, win, dt)
            when = ", ".join(f"{a:.1f}-{b:.1f} h" for a, b in spans[:4]) + (
                " ..." if len(spans) > 4 else "")
            share = float(mask.mean())
            part = "" if share >= UNATTAINABLE_SHARE else " part of the time"
            rec = {"kind": "normal_state", "node": n, "share_of_window": share, "hours": spans}
            if kind == "miss":
                e = plant.lp_error[win[mask], j]
                rec.update(reason="band not shown reachable" + part,
                           model_error_mg_L=float(np.abs(e).max()),
                           detail=f"node {n}: the identified model puts it in band at {when} "
                                  f"({share:.0%} of the window) under its best joint schedule, "
                                  "but EPANET playing that schedule (and once more, corrected "
                                  "by what it missed) leaves it out of band: the model misses "
                                  f"node {n} there by up to {np.abs(e).max():.3f} mg/L (mean "
                                  f"{e.mean():+.3f}){_regime_note(plant)}, so the band is not "
                                  f"shown reachable{_fault_note(scenario, spans, rec)}")
            else:
                rec.update(reason="band unattainable jointly" + part,
                           detail=f"node {n}: in band at {when} ({share:.0%} of the window) "
                                  "only under a schedule that holds fewer node-steps in all: "
                                  f"{LP}, replayed in EPANET, holds it there but {lp_n} "
                                  f"node-steps of the window, {plant.chosen} {best}")
            out.append(rec)
    return out


def _fault_note(scenario, spans: list, rec: dict) -> str:
    """The scenario's non-sensor faults that start before the end of ``spans`` (h): a miss
    then may be the fault's, which the normal-state model the check plays does not know (named
    in ``rec["faults"]`` too)."""
    last = max((b for _a, b in spans), default=0.0) * 3600.0
    hit = [f for f in (getattr(scenario, "faults", None) or []) if f.type != "sensor_fault"
           and f.start < last]
    if not hit:
        return ""
    rec["faults"] = [f.id for f in hit]
    from dwqc_cli.config.units import clock_hm
    what = ", ".join(f"{f.id} ({f.type} on {getattr(f, 'link', None) or getattr(f, 'node', '')}, "
                     f"{clock_hm(f.start)}-{clock_hm(f.end) if f.end is not None else 'end'})"
                     for f in hit[:3])
    return (f"; fault(s) {what} act before or during these hours: the check plays the "
            "normal-state model, which does not describe the network under a fault, so part of "
            "the miss may be the fault's")


def _regime_note(plant) -> str:
    """Why the model may miss: SETPOINT boosters that left the model's linear piece in the
    LP's replay (their inflow above their set-point), if any."""
    if not plant.inactive:
        return ""
    got = ", ".join(f"{b} at {n} control steps" for b, n in list(plant.inactive.items())[:4])
    return ("; in that replay SETPOINT booster(s) passed an inflow above their set-point on "
            f"({got}): outlet = inflow, off the model's linear piece (outlet = set-point)")


def unserved_nodes(scenario, model, controls: dict[str, list[str]], horizon_steps: int) -> list[dict]:
    """The records of :func:`serviceability`."""
    return serviceability(scenario, model, controls, horizon_steps).records
