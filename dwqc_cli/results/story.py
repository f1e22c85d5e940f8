"""What happened in a run, in words: clock times, the fault timeline, the feasibility note.

Used by the HTML report's headline and by ``dwqc simulate``'s printed timeline, so both tell
the same story. Times are hours from the start of the run, shown as clock time ``hh:mm`` (and
``+1d hh:mm`` past 24 h).
"""

from __future__ import annotations

from typing import Any

from dwqc_cli.results.kpis import safety_zone_range


def _sz_max(value: Any) -> float:
    """The largest safety zone (mg/L) in kpis.json's ``safety_zone_mg_L`` (one number, or one
    per monitored node)."""
    if isinstance(value, dict):
        return max((float(v) for v in value.values()), default=0.0)
    return float(value or 0.0)


def clock(hours: float | None, end: bool = False) -> str:
    """Hours from the start -> ``hh:mm`` (``+Nd hh:mm`` from the second day on); ``end``: the
    end of a span, so midnight closing a day reads ``24:00`` of that day (a window 03:00 to
    24 h is ``03:00 – 24:00``, not ``03:00 – +1d 00:00``)."""
    if hours is None or hours != hours:
        return "–"
    m = int(round(float(hours) * 60))
    day, rest = divmod(m, 24 * 60)
    if end and m > 0 and rest == 0:
        day, rest = day - 1, 24 * 60
    text = f"{rest // 60:02d}:{rest % 60:02d}"
    return f"+{day}d {text}" if day else text


def duration_text(hours: float) -> str:
    """A duration in h and min (``2 h``, ``35 min``, ``1 h 30 min``)."""
    m = int(round(hours * 60))
    h, mm = divmod(m, 60)
    if h and mm:
        return f"{h} h {mm} min"
    return f"{h} h" if h else f"{mm} min"


def percent(share: float | None, digits: int = 1) -> str:
    """A 0..1 share as a percentage (``99.9 %``); never rounds a miss up to 100 %."""
    if share is None or share != share:
        return "–"
    v = 100.0 * float(share)
    text = f"{v:.{digits}f}"
    if v < 100.0 and float(text) >= 100.0:
        text = f"{100 - 10 ** -digits:.{digits}f}"
    return f"{text} %"


def timeline(kpis: dict[str, Any]) -> list[tuple[float, str]]:
    """The run's events in time order: faults on/off, the fault management unit's
    assessments, per zone the state change, switching mode and when the new controller runs
    alone (zones with the same change grouped), and nodes no booster could serve."""
    rows: list[tuple[float, str]] = []
    for f in kpis.get("fault_events") or []:
        rows.append((float(f["time_h"]), f"fault {f['fault']} "
                                         f"{'starts' if f['event'] == 'on' else 'cleared'}"))
    for e in kpis.get("operational_state_events") or []:
        now = ", ".join(e.get("faults") or []) or "none"
        rows.append((float(e["time_h"]), f"fault management unit: active faults {now}"))
    sw = kpis.get("switching_events") or []
    groups: dict[tuple, list[str]] = {}
    for k, e in enumerate(sw):
        if e.get("event", "switch") != "switch" or "time_h" not in e:
            continue
        eng = None
        for x in sw[k + 1:]:          # this switch's engage: before the zone's next switch
            if x.get("zone") != e.get("zone"):
                continue
            if x.get("event") == "engaged":
                eng = x
            if x.get("event") in ("engaged", "switch"):
                break
        change = (f"{e.get('from')} → {e.get('to')}" if e.get("from") != e.get("to")
                  else f"{e.get('to')} (controller for the new network)")
        key = (e["time_h"], change, e.get("switching"), eng["time_h"] if eng else None)
        groups.setdefault(key, []).append(str(e.get("zone")))
    for (h, change, mode, eng_h), zones in groups.items():
        tail = f", new controller alone from {clock(eng_h)}" if eng_h is not None else ""
        how = f", {mode} switch" if mode else ""
        rows.append((float(h), f"zone {' / '.join(zones)}: {change}{how}{tail}"))
    for u in kpis.get("unserved_nodes") or []:
        if isinstance(u, dict) and "from_h" in u:
            rows.append((float(u["from_h"]),
                         f"node {u.get('node')} unserved (zone {u.get('zone')}, state "
                         f"{u.get('state')}) for {float(u.get('duration_h', 0)):.1f} h, "
                         f"out of band {float(u.get('out_of_band_h', 0)):.1f} h"))
    for f in (kpis.get("governor") or {}).get("fallbacks") or []:
        nodes = ", ".join(map(str, f["nodes"]))
        why = (f"after the fault, its model put more of node(s) {nodes} in band at the constant "
               f"than the MPC's {'higher' if f['side'] == 'above' else 'lower'} dose held"
               if f.get("evidence") == "model" else
               f"the MPC had kept node(s) {nodes} {f['side']} the band")
        rows.append((float(f["start_s"]) / 3600.0,
                     f"booster {f['booster']} back on its constant dose {f['constant']:g} "
                     f"until {clock(float(f['end_s']) / 3600.0)}: {why}"))
    return sorted(rows, key=lambda r: r[0])


def feasibility_note(kpis: dict[str, Any], control_steps: int | None = None) -> str | None:
    """Why "N of M control steps were not robustly feasible" appears, and whether it matters:
    None when no step needed slack. ``control_steps``: the run's number of control steps."""
    s = kpis.get("solver") or {}
    n = s.get("infeasible_steps") or 0
    if not n:
        return None
    steps = control_steps or 0
    sz = safety_zone_range(kpis.get("safety_zone_mg_L"))[1]
    bands = list((kpis.get("band_mg_L") or {}).values())
    width = min(hi - lo for lo, hi in bands) if bands else None
    inside = kpis.get("in_band_fraction_overall")
    text = (f"{n} control steps{f' of {steps}' if steps else ''} were not robustly feasible: the "
            f"plan computed at those steps had to relax the tightened band (the band shrunk by the "
            f"safety zone, ±{sz:g} mg/L) somewhere in its horizon.")
    if width is not None and sz:
        tight = width - 2 * sz
        text += (f" With a band {width:.2f} mg/L wide the tightened band is only "
                 f"{max(tight, 0):.2f} mg/L wide, narrower than what the models' parameter "
                 f"bounds allow over a long horizon, so a plan that keeps every worst case inside "
                 f"it rarely exists: expected with this band and safety zone, not a fault.")
    if inside is not None:
        text += f" What counts is the true band, held {percent(inside)} of the evaluation window."
    text += (" Where to look: kpis.json solver.infeasible_steps and solver.infeasible_nodes "
             "(steps per node), feasibility_record.parquet when the run wrote one.")
    return text


def change_text(value: float | None, reference: float | None) -> str:
    """``value`` against ``reference`` as a signed whole percentage (``+60 %``, ``-12 %``,
    ``±0 %``); "–" when either is missing or the reference is 0."""
    if value is None or reference is None or not reference:
        return "–"
    d = round(100.0 * (float(value) / float(reference) - 1.0))
    return "±0 %" if d == 0 else f"{d:+d} %"


def hydraulics_alarm(kpis: dict[str, Any]) -> str | None:
    """kpis.json ``hydraulics.message`` when the run's hydraulics are not physical (negative
    pressures, ...), else None (also for runs written before kpis.json had the record)."""
    h = kpis.get("hydraulics")
    if not isinstance(h, dict) or h.get("physical", True) is not False:
        return None
    msg = h.get("message")
    if msg:
        return str(msg)
    n, total = h.get("negative_pressure_junctions"), h.get("junctions")
    return (f"EPANET's hydraulics are not physical: {n} of {total} junctions have negative "
            f"pressure (lowest {h.get('min_pressure')} {h.get('pressure_unit', 'm')}); the "
            "chlorine results below are not to be trusted")


def cost_story(kpis: dict[str, Any]) -> str | None:
    """The result and its cost against constant dosing in one sentence: "99.9 % in band vs
    99.1 % with constant dosing, using 12.60 kg of chlorine vs 7.90 kg (+60 %)"; without a
    constant-dosing comparison the in-band share and the chlorine alone; None without KPIs."""
    inside = kpis.get("in_band_fraction_overall")
    if inside is None:
        return None
    kg = kpis.get("chlorine_injected_kg")
    cd = kpis.get("constant_dosing") if isinstance(kpis.get("constant_dosing"), dict) else {}
    text = f"{percent(inside)} in band"
    if cd.get("in_band_fraction_overall") is not None:
        text += f" vs {percent(cd['in_band_fraction_overall'])} with constant dosing"
    if kg is not None:
        text += f", using {kg:.2f} kg of chlorine"
        ckg = cd.get("chlorine_injected_kg")
        if ckg is not None:
            text += f" vs {ckg:.2f} kg ({change_text(kg, ckg)})"
    return text


def plan_note(kpis: dict[str, Any]) -> str | None:
    """kpis.json ``feedforward`` in plain words for the report's details: which schedule the
    controller corrects around and, where the scenario declares plant faults, how it was
    chosen with them. None without a plan."""
    ff = kpis.get("feedforward")
    if not isinstance(ff, dict) or not ff.get("plan"):
        return None
    text = f"Plan made before the run: {ff['plan']}."
    held = ff.get("node_steps_held") or {}
    free, faulted = held.get("fault_free") or {}, held.get("under_declared_faults") or {}
    if free and faulted:
        from dwqc_cli.planning.faults import FAULT_EVERY_S
        text += (" The scenario declares plant faults, so each candidate schedule was also "
                 f"played with each of them starting every {FAULT_EVERY_S / 3600:g} h of the "
                 "judged window (not only at its declared start), and the plan is the one "
                 "holding the most node-steps in band fault-free plus under the faults at "
                 "their worst start (a candidate that could no longer win stopped early: its "
                 "count is the fewest until then). Node-steps in band, fault-free / with the "
                 "faults at their worst: "
                 + "; ".join(f"{name}: {free[name]} / {faulted.get(name, float('nan')):g}"
                             for name in free) + ".")
    return text


def margin_note(kpis: dict[str, Any], control_steps: int | None = None) -> str | None:
    """kpis.json ``solver.infeasible_steps`` in plain words, for the report's details: what
    the controller gave up at those steps and whether it matters. None when none did."""
    s = kpis.get("solver") or {}
    n = s.get("infeasible_steps") or 0
    if not n:
        return None
    sz = safety_zone_range(kpis.get("safety_zone_mg_L"))[1]
    bands = list((kpis.get("band_mg_L") or {}).values())
    width = min(hi - lo for lo, hi in bands) if bands else None
    inside = kpis.get("in_band_fraction_overall")
    of = f" of {control_steps}" if control_steps else ""
    text = (f"Safety margin: at {n}{of} control steps the controller's plan for the hours "
            f"ahead could not keep every worst case its models allow at least {sz:g} mg/L "
            "inside the band, so it let that margin shrink somewhere in the plan.")
    if width is not None and sz:
        text += (f" With a band {width:.2f} mg/L wide and a {sz:g} mg/L margin on each side "
                 f"only {max(width - 2 * sz, 0):.2f} mg/L is left, so this is expected and "
                 "not a fault.")
    if inside is not None:
        text += f" What counts is the band itself: held {percent(inside)} of the time."
    return text


def natural_key(text: Any) -> list[tuple[int, int, str]]:
    """Sort key putting ids in natural order: 2, 10, 27, J-3, J-12 (not 10, 2, 27)."""
    import re
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", str(text))
            if p]


def natural_sorted(ids: Any) -> list:
    return sorted(ids, key=natural_key)


def undetected_faults(kpis: dict[str, Any], scenario: Any) -> list[str]:
    """Warnings for the plant faults a residual detector never assessed while they were on:
    the controllers then kept the fault-free state's models through them. Nothing for oracle
    detection (faults known by construction) or runs without a fault-management unit.

    Parameters
    ----------
    kpis : dict
        The run's kpis.json (``fault_events``, ``operational_state_events``).
    scenario : Scenario
        Its controller (``fault_detection``) and faults.
    """
    from dwqc_cli.config.models import PLANT_FAULTS
    det = getattr(scenario.controller, "fault_detection", None)
    if det is None or det.mode != "residual" or "operational_state_events" not in kpis:
        return []
    plant = {f.id for f in scenario.faults if f.type in PLANT_FAULTS}
    events = kpis.get("fault_events") or []
    assessed = [(float(e.get("time_h", 0.0)), set(e.get("faults") or []))
                for e in kpis.get("operational_state_events") or []]
    out, seen = [], set()
    for k, e in enumerate(events):
        f = e.get("fault")
        if e.get("event") != "on" or f not in plant or f in seen:
            continue
        t0 = float(e["time_h"])
        t1 = next((float(x["time_h"]) for x in events[k + 1:]
                   if x.get("fault") == f and x.get("event") == "off"), float("inf"))
        # named while on (or within half an hour of its repair): a false alarm naming it at
        # another hour is no detection of it
        if any(t0 - 1e-9 <= t <= t1 + 0.5 and f in fs for t, fs in assessed):
            continue
        out.append(f"fault {f} (on at {clock(float(e['time_h']))}) was never detected: the "
                   f"measured flows and heads stayed within the residual detector's threshold "
                   f"({det.threshold:g}) of the fault-free prediction, so the controllers kept "
                   f"the fault-free models through it (a fault that changes no flow changes "
                   f"nothing they act on; fault_detection.mode: oracle if operators report "
                   f"faults)")
        seen.add(f)
    return out
