"""``report.html``: one self-contained page per run or per comparison of runs.

Everything is inline — figures as base64 PNG, CSS in a <style> block, no scripts — and a
Content-Security-Policy forbids any other source, so the file opens offline and never touches
the network. Sections: network map (zones, boosters, monitored nodes, faulted links dashed),
chlorine per monitored node against the band and the tightened band (safety zone from
``kpis.json``), booster values, operational state and ω per zone (when ``states.parquet``
exists), KPI, solver and event tables; with several runs, a comparison first.

Every figure is an ``<img data-plot="NAME">``; :func:`plot_names` lists the names a report of
given runs contains (the browser test checks each one rendered).
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import re
from pathlib import Path
from typing import Any, Iterable, Sequence

from dwqc_cli import __version__
from dwqc_cli.results import report_plots as plots
from dwqc_cli.results.report_data import ReportError, RunData, event_tables, load_run
from dwqc_cli.results.rundir import atomic_write_text

CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"
_STAGING = re.compile(r"^\.(?P<name>.+)\.partial-\d+-.*$")

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1b263b;
background:#f8f9fa}
header{background:#1d3557;color:#fff;padding:14px 28px}header h1{margin:0;font-size:22px}
header p{margin:4px 0 0;opacity:.85;font-size:13px}
nav{padding:8px 28px;background:#e9ecef;font-size:13px}nav span{margin-right:14px}
main{padding:8px 28px 40px}section{background:#fff;border-radius:6px;padding:14px 20px;
margin:16px 0;box-shadow:0 1px 3px rgba(0,0,0,.08)}
h2{margin:4px 0 10px;font-size:19px}h3{font-size:15px;margin:18px 0 6px;color:#1d3557}
table{border-collapse:collapse;font-size:12.5px;margin:6px 0 10px}
th,td{border-bottom:1px solid #dee2e6;padding:3px 10px;text-align:right}
th:first-child,td:first-child{text-align:left}th{background:#f1f3f5}
td.good{color:#2b9348;font-weight:600}td.warn{color:#b08900;font-weight:600}
td.bad{color:#c1121f;font-weight:600}
figure{margin:8px 0 14px}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:12px;color:#555}dl{display:grid;grid-template-columns:max-content auto;
gap:2px 14px;font-size:13px;margin:4px 0}dt{font-weight:600}dd{margin:0}
.note{color:#8a5a00;font-size:12.5px}
"""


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


# --------------------------------------------------------------------------- html helpers

def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != v:
            return "–"
        if v == 0:
            return "0"
        if abs(v) >= 1000 or abs(v) < 1e-3:
            return f"{v:.{digits}g}"
        return f"{v:.{digits}f}".rstrip("0").rstrip(".") if abs(v) < 1 else f"{v:.{digits}g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, digits) for x in v)
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x, digits)}" for k, x in v.items())
    return str(v)


def _share_class(v: Any) -> str:
    if not isinstance(v, (int, float)) or v != v:
        return ""
    return "good" if v >= 0.99 else ("warn" if v >= 0.9 else "bad")


class Share(float):
    """A 0..1 share: its table cell is coloured (>= 0.99 good, >= 0.9 warning, else bad)."""


def _table(head: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    out = ["<table><thead><tr>", *(f"<th>{_e(h)}</th>" for h in head), "</tr></thead><tbody>"]
    for row in rows:
        out.append("<tr>")
        for cell in row:
            cls = _share_class(cell) if isinstance(cell, Share) else ""
            out.append(f'<td class="{cls}">' if cls else "<td>")
            out.append(_e(_fmt(float(cell) if isinstance(cell, Share) else cell)))
            out.append("</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _share(v: Any) -> Any:
    return Share(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v


def _figure(name: str, data: bytes | None, caption: str) -> str:
    if data is None:
        return ""
    b64 = base64.b64encode(data).decode("ascii")
    return (f'<figure data-plot="{_e(name)}"><img data-plot="{_e(name)}" alt="{_e(caption)}" '
            f'src="data:image/png;base64,{b64}"><figcaption>{_e(caption)}</figcaption></figure>')


# --------------------------------------------------------------------------- sections

def _controller_text(sc: dict[str, Any]) -> str:
    c = sc.get("controller") or {}
    text = str(c.get("type", "?"))
    if c.get("mode"):
        text += f" ({c['mode']}"
        sw = (c.get("switching") or {}).get("mode")
        text += f", {sw} switching)" if sw else ")"
    return text


def _summary(run: RunData) -> str:
    sc, k = run.scenario, run.kpis
    tm = sc.get("time") or {}
    items = [
        ("scenario", sc.get("name")), ("description", sc.get("description") or "–"),
        ("network", Path(str(sc.get("network"))).name),
        ("controller", _controller_text(sc)),
        ("duration", f"{run.duration_h:g} h, control step {float(tm.get('control_step', 0)) / 60:g} min"),
        ("evaluation window", " – ".join(f"{h:g} h" for h in k.get("evaluation_window_h", []))),
        ("boosters", ", ".join(run.boosters) or "–"),
        ("monitored", ", ".join(run.monitored) or "–"),
        ("safety zone", f"±{run.safety_zone:g} mg/L (tightened band)"),
        ("faults", "; ".join(f"{f.id} ({f.type}{' link ' + f.link if f.link else ''}"
                             f"{' node ' + f.node if f.node else ''}) {f.start_h:g}–"
                             f"{'end' if f.end_h is None else f'{f.end_h:g}'} h"
                             for f in run.faults) or "none"),
        ("directory", str(run.path)),
    ]
    if run.manifest:
        m = run.manifest
        items.append(("wall time", f"{_fmt(m.get('wall_s'))} s, peak RSS "
                                   f"{_fmt(m.get('peak_rss_MB'))} MB"))
    return "<dl>" + "".join(f"<dt>{_e(a)}</dt><dd>{_e(b)}</dd>" for a, b in items) + "</dl>"


def _kpi_tables(run: RunData) -> str:
    k = run.kpis
    rows = []
    for n in run.monitored:
        c = (k.get("chlorine_mg_L") or {}).get(n, {})
        lo, hi = run.band[n]
        rows.append([n, f"{lo:g}–{hi:g}", _share((k.get("in_band_fraction") or {}).get(n)),
                     (k.get("below_band_fraction") or {}).get(n),
                     (k.get("above_band_fraction") or {}).get(n),
                     c.get("min"), c.get("mean"), c.get("max")])
    per_node = _table(["monitored node", "band mg/L", "in band", "below", "above", "min mg/L",
                       "mean mg/L", "max mg/L"], rows)
    overall = _table(["KPI", "value"], [
        ["in band, all monitored nodes", _share(k.get("in_band_fraction_overall"))],
        [f"in tightened band (±{run.safety_zone:g} mg/L)",
         _share(k.get("tightened_band_fraction_overall"))],
        ["steps in evaluation window", k.get("steps_in_window")],
        ["chlorine injected (kg)", k.get("chlorine_injected_kg")],
        ["largest injection step (mg/L)", k.get("max_injection_step_mg_L")],
        ["largest injection step in the evaluation window (mg/L)",
         k.get("max_injection_step_in_window_mg_L")],
        ["EPANET warnings", k.get("plant_warnings")],
    ])
    per_booster = ""
    kg = k.get("chlorine_injected_kg_per_booster") or {}
    if kg:
        per_booster = _table(["booster", "injected kg"], [[b, v] for b, v in kg.items()])
    return (f"<h3>KPIs</h3>{overall}<h3>Per monitored node</h3>{per_node}"
            + (f"<h3>Per booster</h3>{per_booster}" if per_booster else ""))


def _solver_tables(run: RunData) -> str:
    s = run.kpis.get("solver") or {}
    rows = [[key, v] for key, v in s.items() if not isinstance(v, (list, dict))]
    nested = [[key, v] for key, v in s.items() if isinstance(v, dict)]
    out = "<h3>Solver statistics</h3>" + _table(["statistic", "value"], rows + nested)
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
        out += "<h3>Per zone</h3>" + _table(
            ["zone", "steps", "state changes", "mean iterations", "max iterations", "controllers"],
            zrows)
    if run.manifest and run.manifest.get("stages_s"):
        out += "<h3>Stage times</h3>" + _table(
            ["stage", "seconds"], [[a, b] for a, b in run.manifest["stages_s"].items()])
    return out


def _event_tables(run: RunData) -> str:
    out = ""
    tables = dict(event_tables(run.kpis))
    un = run.kpis.get("unserved_nodes") if isinstance(run.kpis, dict) else None
    if isinstance(un, list) and un and all(isinstance(v, dict) for v in un):
        # nodes of emergency zones that no booster could serve, and for how long (issue 6)
        tables["unserved_nodes"] = un
    for key, rows in tables.items():
        cols = list(dict.fromkeys(c for r in rows for c in r))
        out += f"<h3>{_e(key.replace('_', ' '))}</h3>" + _table(
            cols, [[r.get(c) for c in cols] for r in rows[:500]])
        if len(rows) > 500:
            out += f'<p class="note">{len(rows) - 500} more rows in kpis.json</p>'
    return out


def _run_section(k: int, run: RunData, label: str) -> str:
    parts = [f'<section id="run{k}"><h2>{_e(label)}</h2>', _summary(run)]
    for note in run.notes:
        parts.append(f'<p class="note">{_e(note)}</p>')
    parts.append(_figure(f"run{k}-map", plots.network_map(run) if run.network is not None else None,
                         "Network map: boosters (triangles), monitored nodes (circles), "
                         "faulted links (dashed red), zones (node colours)"))
    parts.append(_figure(f"run{k}-chlorine", plots.chlorine_panels(run),
                         "Chlorine at each monitored node (mg/L) against the band (shaded) and "
                         "the tightened band (dashed); fault windows grey"))
    parts.append(_figure(f"run{k}-boosters", plots.booster_values(run),
                         "Booster values over time"))
    parts.append(_figure(f"run{k}-states", plots.state_timeline(run),
                         "Operational state and ω per zone"))
    parts.append(_figure(f"run{k}-cooperation", plots.cooperation_panel(run),
                         "Distributed cooperation: sweeps per step and, when compared, the agreed "
                         "plan's cost above the centralised QP's (1e-6 comparator), %"))
    parts.append(_kpi_tables(run))
    parts.append(_solver_tables(run))
    parts.append(_event_tables(run))
    parts.append("</section>")
    return "".join(parts)


def _comparison(runs: Sequence[RunData], labels: Sequence[str]) -> str:
    rows = []
    for r, lab in zip(runs, labels):
        k, s = r.kpis, r.kpis.get("solver") or {}
        mins = [v.get("min") for v in (k.get("chlorine_mg_L") or {}).values() if v.get("min") is not None]
        sw = sum(len(v) for key, v in event_tables(k).items() if "switch" in key)
        rows.append([lab, r.scenario.get("name"), _controller_text(r.scenario),
                     ", ".join(f.id for f in r.faults) or "none",
                     _share(k.get("in_band_fraction_overall")),
                     _share(k.get("tightened_band_fraction_overall")),
                     min(mins) if mins else None, k.get("chlorine_injected_kg"),
                     k.get("max_injection_step_mg_L"), s.get("median_ms"), s.get("p95_ms"),
                     s.get("infeasible_steps"), sw,
                     (r.manifest or {}).get("wall_s")])
    table = _table(["run", "scenario", "controller", "faults", "in band", "in tightened band",
                    "min mg/L", "injected kg", "max step mg/L", "solver median ms", "solver p95 ms",
                    "infeasible steps", "switching events", "wall s"], rows)
    parts = ['<section id="comparison"><h2>Comparison</h2>', table,
             _figure("compare-in-band", plots.compare_in_band(runs, labels),
                     "In-band share per monitored node, one bar per run"),
             _figure("compare-chlorine", plots.compare_chlorine(runs, labels),
                     "Chlorine per monitored node, every run over the band"),
             _figure("compare-omega", plots.compare_omega(runs, labels),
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


def write_report(run_dirs: list[Path], out: Path, record=None, kpis=None) -> Path:
    """Write the report of ``run_dirs`` to ``out`` (atomically) and return ``out``.

    ``record`` (a RunRecord) may be given for a single run being written, so neither the
    network nor the time series is read again; ``kpis`` is used only when the directory has no
    kpis.json yet (the file wins: controllers add switching events to it)."""
    if not run_dirs:
        raise ReportError("no run directories given", fix="pass at least one RUN_DIR")
    runs = []
    for k, d in enumerate(run_dirs):
        d = Path(d)
        single = len(run_dirs) == 1
        # kpis.json on disk wins: controllers add to it (switching events) after the KPIs
        use_kpis = kpis if single and not (d / "kpis.json").is_file() else None
        runs.append(load_run(d, kpis=use_kpis,
                             network=getattr(record, "network", None) if single else None,
                             record=record if single else None, label=run_label(d)))
    return atomic_write_text(out, render_html(runs))
