"""A run's headline, the report's first screen: a warning when the hydraulics are not
physical (before any percentage), the result and its chlorine against constant dosing in one
sentence, the scenario in a line, the KPI cards (any value outside its band flagged) and the
fault timeline. No solver terms: those are in the details further down."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.report_html import esc_html as _e
from dwqc_cli.results.report_html import share_class
from dwqc_cli.results.story import (change_text, clock, cost_story, duration_text,
                                    hydraulics_alarm, percent, timeline)

FAULT_WORDS = {"pipe_break": "pipe break", "pipe_leak": "pipe leak", "valve_fault": "valve fault",
               "pump_failure": "pump failure", "booster_failure": "booster failure",
               "sensor_fault": "sensor fault"}
MAX_EVENTS = 12


def controller_text(sc: dict[str, Any], kpis: dict[str, Any] | None = None) -> str:
    """The controller in a few words: its type (or, for your own controller, its label from
    kpis.json ``controller_label``), mode and switching."""
    c = sc.get("controller") or {}
    label = (kpis or {}).get("controller_label")
    text = str(label) if label and c.get("type") == "python" else str(c.get("type", "?"))
    if c.get("mode"):
        text += f" ({c['mode']}"
        sw = (c.get("switching") or {}).get("mode")
        text += f", {sw} switching)" if sw else ")"
    if c.get("objective") == "economic":
        text += ", economic"
    return text


def fault_text(f) -> str:
    where = f" on link {f.link}" if f.link else (f" at node {f.node}" if f.node else "")
    when = (f"{clock(f.start_h)} – {clock(f.end_h, end=True)} ({duration_text(f.end_h - f.start_h)})"
            if f.end_h is not None else f"from {clock(f.start_h)} to the end")
    return f"{f.id}: {FAULT_WORDS.get(f.type, f.type)}{where}, {when}"


def card(value: str, what: str, cls: str = "", flag: str | None = None) -> str:
    """A KPI card; ``flag`` (e.g. "below the band") marks a value outside its band."""
    mark = f'<em class="flag">⚠ {_e(flag)}</em>' if flag else ""
    cls = f"{cls} flagged".strip() if flag else cls
    return f'<div class="card {cls}"><b>{_e(value)}</b><span>{_e(what)}</span>{mark}</div>'


def extreme(run: RunData, low: bool) -> tuple[str, float, bool] | None:
    """The monitored node furthest below (``low``) or above its band edge over the
    evaluation window: (node, its min / max in mg/L, whether that is outside the band)."""
    c = run.kpis.get("chlorine_mg_L") or {}
    key = "min" if low else "max"
    rows = []
    for n, v in c.items():
        if not isinstance(v, dict) or v.get(key) is None or str(n) not in run.band:
            continue
        lo, hi = run.band[str(n)]
        rows.append((float(v[key]) - lo if low else hi - float(v[key]), str(n), float(v[key])))
    if not rows:
        return None
    margin, n, val = min(rows)
    return n, val, margin < 0


def _band_text(run: RunData, node: str) -> str:
    lo, hi = run.band[node]
    return f"{lo:g}–{hi:g} mg/L"


def cards(run: RunData) -> list[str]:
    """The KPI cards: in band, with constant dosing, chlorine used against constant dosing,
    without control, tightened band, where attainable, lowest and highest chlorine."""
    kp = run.kpis
    inside = kp.get("in_band_fraction_overall")
    cd = kp.get("constant_dosing") if isinstance(kp.get("constant_dosing"), dict) else {}
    out = [card(percent(inside), "in band (all monitored nodes)", share_class(inside))]
    if cd.get("in_band_fraction_overall") is not None:
        out.append(card(percent(cd["in_band_fraction_overall"]),
                        "in band with constant dosing (boosters at their initial values)", "base"))
    kg = kp.get("chlorine_injected_kg")
    if kg is not None:
        ckg = cd.get("chlorine_injected_kg")
        what = (f"chlorine used; constant dosing {ckg:.2f} kg ({change_text(kg, ckg)})"
                if ckg is not None else "chlorine used")
        out.append(card(f"{kg:.2f} kg", what, "cost"))
    if run.baseline is not None:
        out.append(card(percent(run.baseline.in_band_fraction_overall),
                        "in band without control (no dwqc dosing: the network's own "
                        "chlorine sources)", "base"))
    out.append(card(percent(kp.get("tightened_band_fraction_overall")),
                    f"in the band kept {run.safety_zone:g} mg/L from its edges"))
    att, share = kp.get("in_band_fraction_where_attainable"), kp.get("attainable_fraction")
    if isinstance(att, (int, float)) and isinstance(share, (int, float)) and share < 0.999:
        out.append(card(percent(att), f"in band where the boosters could hold it "
                                      f"({percent(share)} of node-steps)", share_class(att)))
    for low in (True, False):
        ext = extreme(run, low)
        if ext:
            n, v, outside = ext
            word = "lowest" if low else "highest"
            flag = (f"{'below' if low else 'above'} the band {_band_text(run, n)}"
                    if outside else None)
            out.append(card(f"{v:.3f} mg/L", f"{word} chlorine (node {n})",
                            "bad" if outside else "", flag))
    return out


def _context(run: RunData) -> str:
    """The scenario in a line: description, faults, controller, window, without control."""
    kp, sc = run.kpis, run.scenario
    win = kp.get("evaluation_window_h") or [0.0, run.duration_h]
    faults = "; ".join(fault_text(f) for f in run.faults)
    text = (f"{_e(sc.get('description') or 'Closed-loop run.')} "
            f"{'Faults: ' + _e(faults) + '.' if faults else 'No faults.'} "
            f"Controller {_e(controller_text(sc, kp))}, {len(run.monitored)} monitored nodes, "
            f"evaluation window {_e(clock(win[0]))} – {_e(clock(win[1], end=True))}")
    base = run.baseline
    if base is not None and base.in_band_fraction_overall is not None:
        text += (f"; without control (no dwqc dosing: the network's own chlorine sources, same "
                 f"plant and faults) "
                 f"<b>{_e(percent(base.in_band_fraction_overall))}</b> in band")
    return text + "."


def _events(kp: dict) -> str:
    events = timeline(kp)
    if not events:
        return ""
    out = ("<h3>What happened</h3><ol class=\"timeline\">" + "".join(
        f"<li><time>{_e(clock(h))}</time> {_e(text)}</li>" for h, text in events[:MAX_EVENTS])
        + "</ol>")
    if len(events) > MAX_EVENTS:
        out += (f'<p class="note">{len(events) - MAX_EVENTS} more events in the details below '
                "and in kpis.json</p>")
    return out


def headline(k: int, run: RunData, unserved: list[dict]) -> str:
    """The run's headline section (``unserved``: nodes no booster can serve, with reasons)."""
    kp, sc = run.kpis, run.scenario
    alarm = hydraulics_alarm(kp)
    alarm_html = f'<p class="alarm" role="alert">{_e(alarm)}</p>' if alarm else ""
    story = cost_story(kp)
    lede = f'<p class="lede">{_e(story)}.</p>' if story else ""
    explain = ""
    if unserved:
        explain = ('<p class="explain">The boosters cannot serve ' + _e("; ".join(
            f"node {u.get('node')} ({u.get('reason')})" for u in unserved)) + ": see "
            "<i>Nodes the boosters cannot serve</i> below.</p>")
    name = sc.get("name")
    title = run.label + (f" (scenario {name})" if name and name != run.label else "")
    return (f'<section class="headline" id="run{k}-headline"><h2>{_e(title)}</h2>{alarm_html}'
            f'{lede}<p class="context">{_context(run)}</p>'
            f'<div class="cards">{"".join(cards(run))}</div>{_events(kp)}{explain}</section>')


def network_name(sc: dict[str, Any]) -> str:
    return Path(str(sc.get("network"))).name
