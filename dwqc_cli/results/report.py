"""``report.html``: one self-contained page per run or per comparison of runs.

Everything is inline — the figures as Plotly figure JSON drawn by plotly.js (embedded once,
:mod:`.report_plotly`), CSS in a <style> block — and a Content-Security-Policy allows only the
page's own two scripts (by their SHA-256) and forbids any other source, so the file opens
offline and never touches the network. A run's section starts with its headline
(:mod:`.report_headline`: a warning first when the hydraulics are not physical, then the result
and its chlorine against constant dosing, the KPI cards, the fault timeline), then chlorine per
monitored node against the band, a zoom around each fault window, the network map, the booster
values, operational state and ω per zone, cooperation, and the tables (:mod:`.report_tables`);
solver and run details are folded away (``<details>``). With several runs, a comparison comes
first: its headline, a table with constant dosing next to each run, and its figures.

Every figure is a ``<div data-plot="NAME">``; :func:`plot_names` lists the names a report of
given runs contains (the browser test checks each one drew).
"""

from __future__ import annotations

import datetime as _dt
import re
from pathlib import Path
from typing import Sequence

from dwqc_cli._version import __version__
from dwqc_cli.results import report_compare as compare
from dwqc_cli.results import report_map
from dwqc_cli.results import report_plotly
from dwqc_cli.results import report_plots as plots
from dwqc_cli.results.report_data import ReportError, RunData, event_tables, load_run
from dwqc_cli.results.report_headline import controller_text, extreme, fault_text, headline
from dwqc_cli.results.report_html import CSS, figure, pct, share, table
from dwqc_cli.results.report_html import esc_html as _e
from dwqc_cli.results.report_tables import (details, kpi_tables, summary, unserved,
                                            unserved_records)
from dwqc_cli.results.rundir import atomic_write_text
from dwqc_cli.results.story import change_text, hydraulics_alarm, percent

_STAGING = re.compile(r"^\.(?P<name>.+)\.partial-\d+-.*$")


def csp() -> str:
    """The page's Content-Security-Policy: its own inline scripts, inline styles, data:
    images; nothing else, nothing from the network."""
    return ("default-src 'none'; img-src data:; style-src 'unsafe-inline'; "
            f"script-src {report_plotly.script_sources()}")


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


def _has_states(r: RunData) -> bool:
    return r.states is not None and not r.states.empty


def plot_names(runs: Sequence[RunData]) -> list[str]:
    """Names of the figures a report of ``runs`` contains, in page order."""
    names: list[str] = []
    if len(runs) > 1:
        names += ["compare-in-band", "compare-chlorine", "compare-difference"]
        if sum(_has_states(r) for r in runs) >= 2:
            names.append("compare-omega")
    for k, r in enumerate(runs):
        names.append(f"run{k}-chlorine")
        names += [f"run{k}-fault{j}" for j, _ in _zoomed(r)]
        if r.network is not None:
            names.append(f"run{k}-map")
        if r.boosters:
            names.append(f"run{k}-boosters")
        if _has_states(r):
            names.append(f"run{k}-states")
        if r.cooperation is not None and not r.cooperation.empty:
            names.append(f"run{k}-cooperation")
    return names


def _zoomed(run: RunData) -> list[tuple[int, object]]:
    """The faults that get a zoom panel: each one whose window holds two samples or more."""
    t = run.chlorine.t_h
    out = []
    for j, f in enumerate(run.faults):
        t0, t1 = plots.zoom_window(run, f)
        if run.monitored and int(((t >= t0 - 1e-9) & (t <= t1 + 1e-9)).sum()) >= 2:
            out.append((j, f))
    return out


def _figures(k: int, run: RunData) -> list[str]:
    parts = [figure(f"run{k}-chlorine", plots.chlorine_figure(run),
                    "Chlorine at each monitored node against the band (shaded) and the band "
                    "kept a safety margin from its edges (dashed); fault windows red, evaluation "
                    "window dotted. Click a node in the legend to hide it, double-click to show "
                    "it alone; the runs without control are in the legend; drag to zoom, "
                    "double-click to reset.")]
    for j, f in _zoomed(run):
        parts.append(figure(f"run{k}-fault{j}", plots.fault_zoom(run, f),
                            f"Zoom on fault {fault_text(f)}: chlorine, booster values"
                            + (" and ω per zone (a ramp: soft switching; a jump: hard "
                               "switching)" if _has_states(run) else "")
                            + "; vertical lines: switching events"))
    parts.append(figure(f"run{k}-map", report_map.network_map(run) if run.network is not None
                        else None,
                        "Network map: monitored nodes filled by their in-band share and ringed "
                        "in their zone's colour; boosters as triangles (hollow: controls no "
                        "monitored node in the normal state), critical pipes orange, faulted "
                        "links dashed red. Hover a node for its id and result."))
    parts.append(figure(f"run{k}-boosters", plots.booster_figure(run),
                        "Each booster's value over the run against its bounds (dashed); the "
                        "legend gives the chlorine each one injected"))
    parts.append(figure(f"run{k}-states", plots.state_figure(run),
                        "Operational state per zone, and the switching weight ω between "
                        "its controllers (0: the old state's alone, 1: the new one's; a ramp "
                        "is soft switching, a jump hard switching)"))
    parts.append(figure(f"run{k}-cooperation", plots.cooperation_figure(run),
                        "Distributed cooperation: sweeps per step and, when compared, the agreed "
                        "plan's cost above the centralised optimum, %"))
    return parts


def _run_section(k: int, run: RunData, label: str) -> str:
    never, _ = unserved_records(run)
    parts = [headline(k, run, never), f'<section id="run{k}">']
    for note in run.notes:
        parts.append(f'<p class="note">{_e(note)}</p>')
    parts += _figures(k, run)
    parts += [f"<h2>{_e(label)}: scenario and KPIs</h2>", summary(run), kpi_tables(run),
              unserved(run), details(run), "</section>"]
    return "".join(parts)


def _constant(r: RunData) -> dict:
    cd = r.kpis.get("constant_dosing")
    return cd if isinstance(cd, dict) else {}


def _comparison_headline(runs: Sequence[RunData], labels: Sequence[str]) -> str:
    """Which run holds the band best, which uses least chlorine, each against its constant
    dosing; hydraulics warnings first."""
    alarms = [f"{lab}: {a}" for r, lab in zip(runs, labels) if (a := hydraulics_alarm(r.kpis))]
    inb = [(r.kpis.get("in_band_fraction_overall"), lab) for r, lab in zip(runs, labels)]
    inb = [(v, lab) for v, lab in inb if v is not None]
    kg = [(r.kpis.get("chlorine_injected_kg"), lab) for r, lab in zip(runs, labels)]
    kg = [(v, lab) for v, lab in kg if v is not None]
    text = ""
    if inb:
        best, worst = max(inb), min(inb)
        if percent(best[0]) == percent(worst[0]) and len(inb) > 1:
            text += f"{'Both' if len(inb) == 2 else 'All'} runs hold the band {percent(best[0])}"
        else:
            text += f"{best[1]} holds the band best: {percent(best[0])} in band"
            if worst[1] != best[1]:
                text += f" (lowest: {worst[1]}, {percent(worst[0])})"
    if kg:
        least, most = min(kg), max(kg)
        if len(kg) > 1 and f"{least[0]:.2f}" == f"{most[0]:.2f}":
            text += (". " if text else "") + (f"{'Both' if len(kg) == 2 else 'All'} use "
                                              f"{least[0]:.2f} kg of chlorine")
        else:
            text += (". " if text else "") + f"{least[1]} uses least chlorine: {least[0]:.2f} kg"
            if most[1] != least[1]:
                text += f" (most: {most[1]}, {most[0]:.2f} kg, {change_text(most[0], least[0])})"
    rows = []
    for r, lab in zip(runs, labels):
        cd = _constant(r)
        if cd.get("in_band_fraction_overall") is not None:
            rows.append(f"{lab}: {percent(r.kpis.get('in_band_fraction_overall'))} vs "
                        f"{percent(cd['in_band_fraction_overall'])} with constant dosing"
                        + (f", {r.kpis['chlorine_injected_kg']:.2f} kg vs "
                           f"{cd['chlorine_injected_kg']:.2f} kg "
                           f"({change_text(r.kpis['chlorine_injected_kg'], cd['chlorine_injected_kg'])})"
                           if r.kpis.get("chlorine_injected_kg") is not None
                           and cd.get("chlorine_injected_kg") is not None else ""))
    out = "".join(f'<p class="alarm" role="alert">{_e(a)}</p>' for a in alarms)
    out += f'<p class="lede">{_e(text)}.</p>' if text else ""
    if rows:
        out += "<ul class=\"against\">" + "".join(f"<li>{_e(x)}</li>" for x in rows) + "</ul>"
    return out


def _comparison_tables(runs: Sequence[RunData], labels: Sequence[str]) -> tuple[str, str]:
    """The comparison's table (the result, constant dosing and chlorine per run: 12 short
    columns, so it fits a 1280 px window) and its details table (steps, clairvoyant, time)."""
    rows, more = [], []
    for r, lab in zip(runs, labels):
        k, cd = r.kpis, _constant(r)
        low = extreme(r, True)
        sw = sum(len(v) for key, v in event_tables(k).items() if "switch" in key)
        rows.append([lab, controller_text(r.scenario, k), ", ".join(f.id for f in r.faults)
                     or "none", share(k.get("in_band_fraction_overall")),
                     pct(cd.get("in_band_fraction_overall")),
                     pct(r.baseline.in_band_fraction_overall) if r.baseline else None,
                     share(k.get("tightened_band_fraction_overall")),
                     low[1] if low else None, k.get("chlorine_injected_kg"),
                     cd.get("chlorine_injected_kg"),
                     change_text(k.get("chlorine_injected_kg"), cd.get("chlorine_injected_kg")),
                     sw])
        more.append([lab, k.get("max_injection_step_in_window_mg_L"),
                     pct((k.get("gap_to_clairvoyant") or {}).get("gap")),
                     (r.manifest or {}).get("wall_s")])
    main = table(["run", "controller", "faults", "in band", "constant dosing", "without control",
                  "in the margin band", "min mg/L", "chlorine kg", "constant dosing kg",
                  "chlorine vs constant", "switching events"], rows)
    details = ('<details class="more"><summary>Run details: largest booster step, gap to the '
               "clairvoyant schedule, wall time</summary>"
               + table(["run", "largest step in the window (mg/L)", "gap to clairvoyant",
                        "wall time (s)"], more) + "</details>")
    return main, details


def _comparison(runs: Sequence[RunData], labels: Sequence[str]) -> str:
    summary_table, more = _comparison_tables(runs, labels)
    parts = ['<section class="headline" id="comparison"><h2>Comparison</h2>',
             _comparison_headline(runs, labels), summary_table, more,
             figure("compare-in-band", compare.compare_in_band(runs, labels),
                    "In-band share per monitored node, one marker per run"),
             figure("compare-chlorine", compare.compare_chlorine(runs, labels),
                    "Chlorine at one monitored node (pick it in the menu), every run over the "
                    "band"),
             figure("compare-difference", compare.compare_difference(runs, labels),
                    f"Difference of each run's chlorine from {labels[0]}'s, per monitored node "
                    "(mg/L): where and when the runs differ"),
             figure("compare-omega", compare.compare_omega(runs, labels),
                    "ω per zone (pick it in the menu), every run with operational states"),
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
        nav.append('<a href="#comparison">Comparison</a>')
    nav += [f'<a href="#run{k}-headline">{_e(lab)}</a>' for k, lab in enumerate(labels)]
    nav.append("</nav>")
    body = [f"<header><h1>{_e(title)}</h1><p>{len(runs)} run(s) · generated {now} · "
            f"dwqc {_e(__version__)}</p></header>", "".join(nav), "<main>"]
    if len(runs) > 1:
        body.append(_comparison(runs, labels))
    body += [_run_section(k, r, lab) for k, (r, lab) in enumerate(zip(runs, labels))]
    body.append("</main>")
    return ("<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta http-equiv=\"Content-Security-Policy\" content=\"{csp()}\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<meta name=\"dwqc-plots\" content=\"{_e(' '.join(plot_names(runs)))}\">"
            f"<title>{_e(title)}</title><style>{CSS}</style></head><body>"
            + "".join(body) + report_plotly.scripts() + "</body></html>\n")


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
