"""``report.html``: one self-contained page per run or per comparison of runs.

Everything is inline — figures as base64 SVG images (our own writer, :mod:`.svg`; an SVG
loaded as ``<img>`` runs nothing), CSS in a <style> block, no scripts — and a
Content-Security-Policy forbids any other source, so the file opens offline and never touches
the network. A run's section starts with its headline (what happened, when, and the result:
in band against the uncontrolled baseline), then the network map coloured by in-band share,
chlorine per monitored node against the band and the tightened band, each booster against its
bounds, operational state and ω per zone (when ``states.parquet`` exists), the timeline and
KPI tables in percentages and clock times; solver and run details are folded away
(``<details>``). With several runs, a comparison comes first.

Every figure is an ``<img data-plot="NAME">``; :func:`plot_names` lists the names a report of
given runs contains (the browser test checks each one rendered).
"""

from __future__ import annotations

import datetime as _dt
import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dwqc_cli._version import __version__
from dwqc_cli.results import report_compare as compare
from dwqc_cli.results import report_map
from dwqc_cli.results import report_plots as plots
from dwqc_cli.results.report_data import ReportError, RunData, event_tables, load_run
from dwqc_cli.results.report_html import CSS, figure, fmt, pct, share, share_class, table
from dwqc_cli.results.report_html import esc_html as _e
from dwqc_cli.results.rundir import atomic_write_text
from dwqc_cli.results.story import clock, duration_text, feasibility_note, percent, timeline

CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"
_STAGING = re.compile(r"^\.(?P<name>.+)\.partial-\d+-.*$")


def run_label(path: Path) -> str:
    """The run's name: its directory name (the target name while a run is being staged)."""
    m = _STAGING.match(path.name)
    return m.group("name") if m else path.name


def _labels(runs: Sequence[RunData]) -> list[str]:
    labels = [r.label for r in runs]
    seen: dict[str, int] = {}
    out = []
    for lab in labels:
        if labels.count(lab) > 1:
            seen[lab] = seen.get(lab, 0) + 1
            out.append(f"{lab} #{seen[lab]}")
        else:
            out.append(lab)
    return out


def plot_names(runs: Sequence[RunData]) -> list[str]:
    """Names of the figures a report of ``runs`` contains, in page order."""
    names: list[str] = []
    if len(runs) > 1:
        names += ["compare-in-band", "compare-chlorine"]
        if sum(r.states is not None and not r.states.empty for r in runs) >= 2:
            names.append("compare-omega")
    for k, r in enumerate(runs):
        if r.network is not None:
            names.append(f"run{k}-map")
        names.append(f"run{k}-chlorine")
        if r.boosters:
            names.append(f"run{k}-boosters")
        if r.states is not None and not r.states.empty:
            names.append(f"run{k}-states")
        if r.cooperation is not None and not r.cooperation.empty:
            names.append(f"run{k}-cooperation")
    return names


# --------------------------------------------------------------------------- sections

def _controller_text(sc: dict[str, Any]) -> str:
    c = sc.get("controller") or {}
    text = str(c.get("type", "?"))
    if c.get("mode"):
        text += f" ({c['mode']}"
        sw = (c.get("switching") or {}).get("mode")
        text += f", {sw} switching)" if sw else ")"
    if c.get("objective") == "economic":
        text += ", economic"
    return text


FAULT_WORDS = {"pipe_break": "pipe break", "pipe_leak": "pipe leak", "valve_fault": "valve fault",
               "pump_failure": "pump failure", "booster_failure": "booster failure",
               "sensor_fault": "sensor fault"}


def _fault_text(f) -> str:
    where = f" on link {f.link}" if f.link else (f" at node {f.node}" if f.node else "")
    when = (f"{clock(f.start_h)} – {clock(f.end_h, end=True)} ({duration_text(f.end_h - f.start_h)})"
            if f.end_h is not None else f"from {clock(f.start_h)} to the end")
    return f"{f.id}: {FAULT_WORDS.get(f.type, f.type)}{where}, {when}"


def _card(value: str, what: str, cls: str = "") -> str:
    return f'<div class="card {cls}"><b>{_e(value)}</b><span>{_e(what)}</span></div>'


def _worst_node(run: RunData) -> tuple[str, float] | None:
    c = run.kpis.get("chlorine_mg_L") or {}
    mins = [(n, v.get("min")) for n, v in c.items() if v.get("min") is not None]
    return min(mins, key=lambda x: x[1]) if mins else None


def _headline(k: int, run: RunData) -> str:
    """What happened, when, and the result against the uncontrolled baseline."""
    kp, sc = run.kpis, run.scenario
    win = kp.get("evaluation_window_h") or [0.0, run.duration_h]
    inside = kp.get("in_band_fraction_overall")
    base = run.baseline
    faults = "; ".join(_fault_text(f) for f in run.faults)
    lede = (f"{_e(sc.get('description') or 'Closed-loop run')} "
            f"{'Faults: ' + _e(faults) + '.' if faults else 'No faults.'} "
            f"Controller {_e(_controller_text(sc))}: the {len(run.monitored)} monitored nodes were "
            f"in their band <b>{_e(percent(inside))}</b> of the evaluation window "
            f"({_e(clock(win[0]))} – {_e(clock(win[1], end=True))})")
    if base is not None and base.in_band_fraction_overall is not None:
        lede += (f", against <b>{_e(percent(base.in_band_fraction_overall))}</b> without control "
                 "(the .inp's own sources, same plant and faults)")
    cd = kp.get("constant_dosing") if isinstance(kp.get("constant_dosing"), dict) else None
    if cd and cd.get("in_band_fraction_overall") is not None:
        diff = (inside - cd["in_band_fraction_overall"]) if inside is not None else None
        verdict = ("" if diff is None else " — better" if diff > 5e-4 else
                   " — worse" if diff < -5e-4 else " — the same")
        kg = cd.get("chlorine_injected_kg")
        lede += (f"; <b>{_e(percent(cd['in_band_fraction_overall']))}</b> with every booster held "
                 f"at its initial value (constant dosing{', ' + format(kg, '.2f') + ' kg' if kg else ''})"
                 f"{_e(verdict)}")
    lede += "."
    cards = [_card(percent(inside), "in band (all monitored nodes)", share_class(inside))]
    if cd and cd.get("in_band_fraction_overall") is not None:
        cards.append(_card(percent(cd["in_band_fraction_overall"]),
                           "in band with constant dosing (boosters at their initial values)",
                           "base"))
    if base is not None:
        cards.append(_card(percent(base.in_band_fraction_overall), "in band without control",
                           "base"))
    tight = kp.get("tightened_band_fraction_overall")
    cards.append(_card(percent(tight), f"in the tightened band (±{run.safety_zone:g} mg/L)"))
    att, share = kp.get("in_band_fraction_where_attainable"), kp.get("attainable_fraction")
    if isinstance(att, (int, float)) and isinstance(share, (int, float)) and share < 0.999:
        cards.append(_card(percent(att), f"in band where the boosters could hold it "
                                         f"({percent(share)} of node-steps)"))
    worst = _worst_node(run)
    if worst:
        cards.append(_card(f"{worst[1]:.3f} mg/L", f"lowest chlorine (node {worst[0]})"))
    if kp.get("chlorine_injected_kg") is not None:
        cards.append(_card(f"{kp['chlorine_injected_kg']:.2f} kg", "chlorine injected"))
    events = timeline(kp)
    story = ""
    if events:
        story = "<h3>What happened</h3><ol class=\"timeline\">" + "".join(
            f"<li><time>{_e(clock(h))}</time> {_e(text)}</li>" for h, text in events[:40]) + "</ol>"
        if len(events) > 40:
            story += f'<p class="note">{len(events) - 40} more events in kpis.json</p>'
    note = feasibility_note(kp, control_steps=max(len(run.chlorine.t_h) - 1, 0))
    explain = f'<p class="explain">{_e(note)}</p>' if note else ""
    never, _ = _unserved_records(run)
    if never:
        explain += ('<p class="explain">The boosters cannot serve ' + _e("; ".join(
            f"node {u.get('node')} ({u.get('reason')})" for u in never)) + ": see "
            "<i>Nodes the boosters cannot serve</i> below.</p>")
    name = sc.get("name")
    title = run.label + (f" (scenario {name})" if name and name != run.label else "")
    return (f'<section class="headline" id="run{k}-headline"><h2>{_e(title)}</h2>'
            f'<p class="lede">{lede}</p><div class="cards">{"".join(cards)}</div>'
            f"{story}{explain}</section>")


def _summary(run: RunData) -> str:
    sc, k = run.scenario, run.kpis
    tm = sc.get("time") or {}
    items = [
        ("network", Path(str(sc.get("network"))).name),
        ("controller", _controller_text(sc)),
        ("duration", f"{duration_text(run.duration_h)}, control step "
                     f"{duration_text(float(tm.get('control_step', 0)) / 3600)}"),
        ("evaluation window", " – ".join(clock(h, end=i == 1)
                                   for i, h in enumerate(k.get("evaluation_window_h", [])))),
        ("boosters", ", ".join(run.boosters) or "–"),
        ("monitored", ", ".join(run.monitored) or "–"),
        ("safety zone", f"±{run.safety_zone:g} mg/L (tightened band)"),
        ("faults", "; ".join(_fault_text(f) for f in run.faults) or "none"),
        ("run directory", str(run.display_dir or run.path)),
    ]
    return "<dl>" + "".join(f"<dt>{_e(a)}</dt><dd>{_e(b)}</dd>" for a, b in items) + "</dl>"


def _kpi_tables(run: RunData) -> str:
    k = run.kpis
    base = run.baseline.in_band_fraction if run.baseline is not None else {}
    const = (k.get("constant_dosing") or {}).get("in_band_fraction") or {}
    rows = []
    for n in run.monitored:
        c = (k.get("chlorine_mg_L") or {}).get(n, {})
        lo, hi = run.band[n]
        row = [n, f"{lo:g}–{hi:g}", share((k.get("in_band_fraction") or {}).get(n))]
        if const:
            row.append(pct(const.get(n)))
        if base:
            row.append(pct(base.get(n)))
        rows.append(row + [pct((k.get("below_band_fraction") or {}).get(n)),
                           pct((k.get("above_band_fraction") or {}).get(n)),
                           c.get("min"), c.get("mean"), c.get("max")])
    head = (["monitored node", "band mg/L", "in band"]
            + (["in band at constant dosing"] if const else [])
            + (["in band without control"] if base else []))
    per_node = table(head + ["below band", "above band", "min mg/L", "mean mg/L", "max mg/L"],
                      rows)
    overall_rows = [
        ["in band, all monitored nodes", share(k.get("in_band_fraction_overall"))],
        [f"in the tightened band (±{run.safety_zone:g} mg/L)",
         share(k.get("tightened_band_fraction_overall"))],
    ]
    if run.baseline is not None:
        overall_rows.append(["in band without control (uncontrolled baseline)",
                             pct(run.baseline.in_band_fraction_overall)])
    overall_rows += [
        ["control steps in the evaluation window", k.get("steps_in_window")],
        ["chlorine injected (kg)", k.get("chlorine_injected_kg")],
        ["largest injection step in the evaluation window (mg/L)",
         k.get("max_injection_step_in_window_mg_L")],
        ["largest injection step, start-up included (mg/L)", k.get("max_injection_step_mg_L")],
        ["EPANET warnings", k.get("plant_warnings")],
    ]
    overall_rows += _yardstick_rows(k)
    overall = table(["KPI", "value"], overall_rows)
    per_booster = ""
    kg = k.get("chlorine_injected_kg_per_booster") or {}
    if kg:
        bounds = run.bounds
        zoneless = set(run.zoneless_boosters)
        per_booster = table(
            ["booster", "type", "bounds mg/L (MASS: mg/min)", "injected kg",
             "controls (normal state)"],
            [[b, bounds.get(b, (0, 0, "?"))[2],
              f"{bounds[b][0]:g}–{bounds[b][1]:g}" if b in bounds else "–", v,
              "no monitored node" if b in zoneless else
              (", ".join((run.zones or {}).get(b, [])) or "–")] for b, v in kg.items()])
    return (f"<h3>KPIs</h3>{overall}<h3>Per monitored node</h3>{per_node}"
            + (f"<h3>Per booster</h3>{per_booster}" if per_booster else ""))


def _yardstick_rows(k: dict) -> list[list]:
    """The IJCAI-25 challenge metrics and the gap to the clairvoyant schedule, where kpis.json
    has them."""
    rows = []
    ch = k.get("challenge_metrics") or {}
    if ch:
        rows += [["challenge: cost of control (sum of the booster values over the control "
                  "steps, mg/L x steps, unit-free; the mass is the chlorine injected above)",
                  f"{ch.get('cost_injection_sum', 0):.1f}"],
                 ["challenge: smoothness (max over boosters of mean |du|, mg/L)",
                  ch.get("smoothness_mg_L_per_step")],
                 ["challenge: bound violation (mean per node-step, mg/L)",
                  ch.get("bound_violation_mg_L")],
                 ["challenge: fairness (max - min of per-node mean violation, mg/L)",
                  ch.get("fairness_mg_L")]]
    gap = k.get("gap_to_clairvoyant")
    if gap:
        rows += [["in band, clairvoyant schedule of this plant (yardstick"
                  + ("" if gap.get("upper_bound", True) else
                     "; with SETPOINT boosters an approximation, not an upper bound") + ")",
                  pct(gap.get("clairvoyant_in_band_fraction"))],
                 ["gap to clairvoyant (its in-band share minus this run's)",
                  pct(gap.get("gap"))],
                 ["chlorine injected by the clairvoyant schedule (kg)",
                  gap.get("clairvoyant_chlorine_kg")]]
    return rows


def _unserved_records(run: RunData) -> tuple[list[dict], list[dict]]:
    """kpis.json's unserved nodes: (nodes no booster can serve in the normal state, with the
    reason; nodes of emergency zones left unserved during a fault, with when and how long)."""
    un = run.kpis.get("unserved_nodes")
    if not isinstance(un, list):
        return [], []
    recs = [u for u in un if isinstance(u, dict)]
    return ([u for u in recs if "from_h" not in u], [u for u in recs if "from_h" in u])


def _unserved(run: RunData) -> str:
    never, during = _unserved_records(run)
    out = ""
    if never:
        out += ("<h3>Nodes the boosters cannot serve</h3><p class=\"note\">Found from "
                "the partition and the models of the normal state, all or part of the time, and checked "
                "against the EPANET runs: a node-step a run held in band is not claimed."
                + (" Where a fault acts before or during those hours the detail names it: the "
                   "normal-state models do not describe the network under a fault."
                   if any(u.get("faults") for u in never) else "") + "</p>"
                + table(["node", "reason", "detail"],
                        [[u.get("node"), u.get("reason"), u.get("detail")] for u in never]))
    if during:
        rows = [[u.get("node"), u.get("zone"), u.get("state"), clock(u.get("from_h")),
                 duration_text(float(u.get("duration_h") or 0)),
                 duration_text(float(u.get("out_of_band_h") or 0))] for u in during]
        out += ("<h3>Unserved nodes</h3><p class=\"note\">Monitored nodes of an emergency zone "
                "that no booster could serve, and for how long.</p>"
                + table(["node", "zone", "state", "from", "for", "out of band"], rows))
    return out


def _record_value(key: str, v: Any) -> Any:
    if key == "time_h" and isinstance(v, (int, float)):
        return clock(v)
    if isinstance(v, list):
        return ", ".join(str(x) for x in v) or "–"
    return v


def _event_tables(run: RunData) -> str:
    """The event records of kpis.json (clock times, lists as text)."""
    out = ""
    for key, rows in event_tables(run.kpis).items():
        if any("time_s" in r for r in rows):
            rows = [{"time_h": r["time_s"] / 3600.0, **{c: v for c, v in r.items()
                                                         if c not in ("time_s", "time_h")}}
                    for r in rows]
        cols = list(dict.fromkeys(c for r in rows for c in r))
        head = ["time" if c == "time_h" else c.replace("_", " ") for c in cols]
        out += f"<h3>{_e(key.replace('_', ' '))}</h3>" + table(
            head, [[_record_value(c, r.get(c)) for c in cols] for r in rows[:500]])
        if len(rows) > 500:
            out += f'<p class="note">{len(rows) - 500} more rows in kpis.json</p>'
    return out


SOLVER_WORDS = {"steps": "QP solves", "median_ms": "solve time, median (ms)",
                "p95_ms": "solve time, 95th percentile (ms)", "max_ms": "solve time, max (ms)",
                "mean_iterations": "OSQP iterations, mean",
                "infeasible_steps": "steps not robustly feasible (tightened band relaxed)",
                "controller_step_median_ms": "controller step, median (ms)"}


def _nested_text(v: Any) -> str:
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_nested_text(x)}" for k, x in v.items()) or "–"
    if isinstance(v, list):
        if len(v) > 12 and all(isinstance(x, (int, float)) for x in v):   # a per-step series
            a = np.asarray(v, dtype=float)
            return (f"median {fmt(float(np.median(a)))}, p95 {fmt(float(np.percentile(a, 95)))}, "
                    f"max {fmt(float(a.max()))} ({a.size} values)")
        return ", ".join(_nested_text(x) for x in v) or "–"
    return fmt(v)


def _details(run: RunData) -> str:
    """Solver statistics, per-zone solver table, stage times, event records: folded away."""
    s = run.kpis.get("solver") or {}
    rows = [[SOLVER_WORDS.get(key, key.replace("_", " ")), v] for key, v in s.items()
            if not isinstance(v, (list, dict))]
    rows += [[key.replace("_", " "), _nested_text(v)] for key, v in s.items()
             if isinstance(v, dict) and key != "states"]
    out = "<h3>Solver</h3>" + table(["statistic", "value"], rows)
    if isinstance(s.get("states"), dict):
        out += "<h3>Operational states the controller was built for</h3>" + table(
            ["state", "faults", "zone states"],
            [[name, ", ".join(d.get("faults") or []) or "none",
              _nested_text(d.get("agent_state") or {})] for name, d in s["states"].items()
             if isinstance(d, dict)])
    st = run.states
    if st is not None and not st.empty:
        zrows = []
        for z, d in st.groupby("zone", sort=False):
            it = d["iterations"] if "iterations" in d.columns else None
            changes = int((d["state"] != d["state"].shift()).sum()) - 1
            zrows.append([z, len(d), changes,
                          float(it.mean()) if it is not None else None,
                          float(it.max()) if it is not None else None,
                          ", ".join(sorted(d["controller"].astype(str).unique()))
                          if "controller" in d.columns else "–"])
        out += "<h3>Per zone</h3>" + table(
            ["zone", "steps", "state changes", "mean iterations", "max iterations", "controllers"],
            zrows)
    if run.manifest:
        m = run.manifest
        stages = m.get("stages_s") or {}
        out += "<h3>Run</h3>" + table(["", "value"], [
            ["wall time (s)", m.get("wall_s")], ["peak memory (MB)", m.get("peak_rss_MB")],
            ["dwqc", m.get("dwqc_version")], ["EPANET", m.get("epanet_version")],
            *[[f"stage: {a.removesuffix('_s').replace('_', ' ')} (s)", b]
              for a, b in stages.items()]])
    out += _event_tables(run)
    return f"<details><summary>Solver, run and event details</summary>{out}</details>"


def _run_section(k: int, run: RunData, label: str) -> str:
    parts = [_headline(k, run), f'<section id="run{k}"><h2>{_e(label)}: details</h2>',
             _summary(run)]
    for note in run.notes:
        parts.append(f'<p class="note">{_e(note)}</p>')
    parts.append(figure(f"run{k}-map", report_map.network_map(run) if run.network is not None else None,
                         "Network map: monitored nodes filled by their in-band share and ringed "
                         "in their zone's colour; boosters as triangles (hollow: controls no "
                         "monitored node in the normal state), critical pipes orange, faulted "
                         "links dashed red"))
    parts.append(figure(f"run{k}-chlorine", plots.chlorine_panels(run),
                         "Chlorine at each monitored node (mg/L) against the band (shaded) and "
                         "the tightened band (dashed), the uncontrolled run in grey, fault "
                         "windows red, evaluation window dotted"))
    parts.append(figure(f"run{k}-boosters", plots.booster_values(run),
                         "Each booster's value against its bounds (dashed)"))
    parts.append(figure(f"run{k}-states", plots.state_timeline(run),
                         "Operational state and ω per zone"))
    parts.append(figure(f"run{k}-cooperation", plots.cooperation_panel(run),
                         "Distributed cooperation: sweeps per step and, when compared, the agreed "
                         "plan's cost above the centralised QP's (1e-6 comparator), %"))
    parts.append(_kpi_tables(run))
    parts.append(_unserved(run))
    parts.append(_details(run))
    parts.append("</section>")
    return "".join(parts)


def _comparison(runs: Sequence[RunData], labels: Sequence[str]) -> str:
    rows = []
    for r, lab in zip(runs, labels):
        k, s = r.kpis, r.kpis.get("solver") or {}
        worst = _worst_node(r)
        sw = sum(len(v) for key, v in event_tables(k).items() if "switch" in key)
        rows.append([lab, r.scenario.get("name"), _controller_text(r.scenario),
                     ", ".join(f.id for f in r.faults) or "none",
                     share(k.get("in_band_fraction_overall")),
                     pct(r.baseline.in_band_fraction_overall) if r.baseline else None,
                     share(k.get("tightened_band_fraction_overall")),
                     worst[1] if worst else None, k.get("chlorine_injected_kg"),
                     k.get("max_injection_step_in_window_mg_L"),
                     (k.get("challenge_metrics") or {}).get("bound_violation_mg_L"),
                     pct((k.get("gap_to_clairvoyant") or {}).get("gap")), s.get("median_ms"),
                     s.get("infeasible_steps"), sw, (r.manifest or {}).get("wall_s")])
    summary = table(["run", "scenario", "controller", "faults", "in band", "without control",
                     "in tightened band", "min mg/L", "injected kg", "max step mg/L",
                     "mean violation mg/L", "gap to clairvoyant",
                     "solver median ms", "steps not robustly feasible", "switching events",
                     "wall s"], rows)
    parts = ['<section id="comparison"><h2>Comparison</h2>', summary,
             figure("compare-in-band", compare.compare_in_band(runs, labels),
                     "In-band share per monitored node, one marker per run"),
             figure("compare-chlorine", compare.compare_chlorine(runs, labels),
                     "Chlorine per monitored node, every run over the band"),
             figure("compare-omega", compare.compare_omega(runs, labels),
                     "ω per zone, every run with operational states"),
             "</section>"]
    return "".join(parts)


def render_html(runs: Sequence[RunData]) -> str:
    """The report page for ``runs`` (one run: its report; several: comparison first)."""
    labels = _labels(runs)
    title = (f"dwqc report — {labels[0]}" if len(runs) == 1
             else f"dwqc comparison — {len(runs)} runs")
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    nav = ['<nav>']
    if len(runs) > 1:
        nav.append('<span>Comparison</span>')
    nav += [f"<span>{_e(lab)}</span>" for lab in labels]
    nav.append("</nav>")
    body = [f"<header><h1>{_e(title)}</h1><p>{len(runs)} run(s) · generated {now} · "
            f"dwqc {_e(__version__)}</p></header>", "".join(nav), "<main>"]
    if len(runs) > 1:
        body.append(_comparison(runs, labels))
    body += [_run_section(k, r, lab) for k, (r, lab) in enumerate(zip(runs, labels))]
    body.append("</main>")
    return ("<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta http-equiv=\"Content-Security-Policy\" content=\"{CSP}\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<meta name=\"dwqc-plots\" content=\"{_e(' '.join(plot_names(runs)))}\">"
            f"<title>{_e(title)}</title><style>{CSS}</style></head><body>"
            + "".join(body) + "</body></html>\n")


def display_dir(path: Path) -> Path:
    """The directory a report names: the run's final directory while it is being staged."""
    path = Path(path).resolve()
    m = _STAGING.match(path.name)
    return path.parent / m.group("name") if m else path


def write_report(run_dirs: list[Path], out: Path, record=None, kpis=None, baseline=None,
                 facts=None) -> Path:
    """Write the report of ``run_dirs`` to ``out`` (atomically) and return ``out``.

    ``record`` (a RunRecord) may be given for a single run being written, so neither the
    network nor the time series is read again; ``kpis`` is used only when the directory has no
    kpis.json yet (the file wins: controllers add switching events to it); ``baseline`` (the
    uncontrolled run's RunRecord, single run only) instead of ``baseline.parquet``; ``facts``
    the normal state's zones and critical pipes (single run only) when the caller has them."""
    if not run_dirs:
        raise ReportError("no run directories given", fix="pass at least one RUN_DIR")
    runs = []
    single = len(run_dirs) == 1
    for d in run_dirs:
        d = Path(d)
        # kpis.json on disk wins: controllers add to it (switching events) after the KPIs
        use_kpis = kpis if single and not (d / "kpis.json").is_file() else None
        runs.append(load_run(d, kpis=use_kpis,
                             network=getattr(record, "network", None) if single else None,
                             record=record if single else None, label=run_label(d),
                             baseline=baseline if single else None,
                             display_dir=display_dir(d), facts=facts if single else None))
    return atomic_write_text(out, render_html(runs))
