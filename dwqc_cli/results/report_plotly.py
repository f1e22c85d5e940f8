"""Plotly figures in the report: shared axes, colours and the page's embedding.

A figure is a plain Plotly figure dict (``{"data": [...], "layout": {...}}``) built here from
numpy arrays; plotly.js draws it in the browser (zoom, hover, legend toggles). The Python
``plotly`` package is used only as the source of ``plotly.min.js``, located without importing
it (:func:`plotly_js`), so neither ``dwqc simulate`` nor ``dwqc report`` pays plotly's import
and no figure goes through its (slow) validation; the tests validate every figure with
``plotly.graph_objects``. The script is embedded once per page and allowed by its SHA-256 in
the page's Content-Security-Policy, so the report stays one file that works offline and runs
nothing else.

Time axes are Plotly date axes over day 1 of 1970 (x in ms from the run's start), shown as
clock time ``hh:mm`` with ``day N`` on hover, the same clock as the report's text.
Every user-given string (node, booster, fault ids) passes through :func:`esc` before it
reaches a figure: plotly.js reads its text as a small subset of HTML.
"""

from __future__ import annotations

import base64
import hashlib
import html
import importlib.util
import json
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import numpy as np

MS_PER_H = 3_600_000.0
FONT = 'system-ui, -apple-system, "Segoe UI", Roboto, sans-serif'
# 24 distinct line colours (Plotly's Dark24 and D3's category10): 13+ monitored nodes stay apart
PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf", "#2E91E5", "#E15F99", "#1CA71C", "#FB0D0D",
           "#DA16FF", "#222A2A", "#B68100", "#750D86", "#EB663B", "#511CFB", "#00A08B",
           "#FB00D1", "#FC0080", "#B2828D"]
BAND = "#2a9d8f"
FAULT = "#e63946"
BASELINE = "#8d99ae"
STATE_COLORS = {"normal": "#b7e4c7", "disturbed": "#f4a261", "fault": "#f4a261",
                "recovering": "#a8dadc", "switching": "#90caf9", "emergency": "#e63946"}
CONFIG = {"responsive": True, "displaylogo": False,
          "modeBarButtonsToRemove": ["select2d", "lasso2d", "autoScale2d"],
          "toImageButtonOptions": {"format": "png", "scale": 2}}
INIT_JS = ("(function(){var c=JSON.parse(document.getElementById('dwqc-plot-config')"
           ".textContent);document.querySelectorAll('script[data-fig]').forEach(function(s){"
           "var f=JSON.parse(s.textContent);Plotly.newPlot(document.getElementById("
           "'plot-'+s.dataset.fig),f.data,f.layout,c);});})();")


def esc(text: Any) -> str:
    """``text`` as plotly.js shows it literally (its labels read ``<b>``, ``<br>``, ``&..;``)."""
    return html.escape(str(text), quote=False)


def color(k: int) -> str:
    return PALETTE[k % len(PALETTE)]


def ms(t_h: Any) -> list:
    """Hours from the start -> x values of a time axis (ms, whole numbers)."""
    return np.round(np.asarray(t_h, dtype=float) * MS_PER_H).astype(np.int64).tolist()


def values(y: Any, digits: int = 4) -> list:
    """A float array as a JSON list, rounded, NaN as null (a gap in the line)."""
    a = np.round(np.asarray(y, dtype=float), digits)
    out = a.tolist()
    if not np.isfinite(a).all():
        out = [v if v == v and abs(v) != float("inf") else None for v in out]
    return out


def time_axis(t0_h: float, t1_h: float, **extra) -> dict:
    """A clock-time x axis over ``t0_h``..``t1_h`` hours from the start."""
    ax = {"type": "date", "range": [t0_h * MS_PER_H, t1_h * MS_PER_H], "tickformat": "%H:%M",
          "hoverformat": "%H:%M, day %-j", "showgrid": True, "gridcolor": "#edf0f2",
          "title": {"text": "time of day (hh:mm), from the run's start at 00:00 of day 1"},
          "linecolor": "#adb5bd", "ticks": "outside", "automargin": True}
    ax.update(extra)
    return ax


def day_marks(t0_h: float, t1_h: float) -> tuple[list[dict], list[dict]]:
    """Midnight lines and ``day N`` labels inside ``t0_h``..``t1_h`` (shapes, annotations)."""
    shapes, notes = [], []
    for d in range(int(t0_h // 24) + 1, int(np.ceil(t1_h / 24))):
        x = d * 24 * MS_PER_H
        shapes.append({"type": "line", "xref": "x", "yref": "paper", "x0": x, "x1": x, "y0": 0,
                       "y1": 1, "line": {"color": "#6c757d", "width": 1, "dash": "dot"}})
        notes.append({"x": x, "xref": "x", "y": 1, "yref": "paper", "text": f"day {d + 1}",
                      "showarrow": False, "xanchor": "left", "yanchor": "top",
                      "font": {"size": 11, "color": "#6c757d"}})
    return shapes, notes


def layout(height: int, ytitle: str, **extra) -> dict:
    """The common layout: white plot, legend at the right, unified hover along x."""
    out = {"height": height, "margin": {"l": 70, "r": 20, "t": 40, "b": 50},
           "font": {"family": FONT, "size": 12, "color": "#1b263b"},
           "paper_bgcolor": "#ffffff", "plot_bgcolor": "#ffffff", "hovermode": "x unified",
           "legend": {"font": {"size": 11}, "groupclick": "togglegroup", "tracegroupgap": 2},
           "yaxis": {"title": {"text": ytitle}, "gridcolor": "#edf0f2", "zeroline": False,
                     "linecolor": "#adb5bd", "ticks": "outside", "automargin": True}}
    out.update(extra)
    return out


def fault_shapes(faults: Sequence[Any], duration_h: float, yref: str = "paper",
                 legend: bool = True) -> tuple[list[dict], list[dict]]:
    """Each fault window shaded red (one legend entry), its id written at the top."""
    shapes, notes = [], []
    for k, f in enumerate(faults):
        stop = f.end_h if f.end_h is not None else duration_h
        shapes.append({"type": "rect", "xref": "x", "yref": yref, "x0": f.start_h * MS_PER_H,
                       "x1": stop * MS_PER_H, "y0": 0, "y1": 1, "fillcolor": FAULT,
                       "opacity": 0.13, "line": {"width": 1, "color": FAULT}, "layer": "below",
                       "name": "fault window", "showlegend": legend and k == 0,
                       "legendgroup": "fault"})
        notes.append({"x": f.start_h * MS_PER_H, "xref": "x", "y": 1, "yref": "paper",
                      "text": esc(f.id), "showarrow": False, "xanchor": "left",
                      "yanchor": "bottom", "font": {"size": 11, "color": FAULT}})
    return shapes, notes


def hline(y: float, color_: str, dash: str, name: str | None = None, width: float = 1.2,
          yref: str = "y", group: str | None = None) -> dict:
    """A horizontal line across the plot at ``y`` (a legend entry when ``name`` is given)."""
    shape = {"type": "line", "xref": "paper", "yref": yref, "x0": 0, "x1": 1, "y0": y, "y1": y,
             "line": {"color": color_, "width": width, "dash": dash}, "layer": "below"}
    if name:
        shape.update(name=name, showlegend=True, legendgroup=group or name)
    elif group:
        shape.update(legendgroup=group)
    return shape


def band_rect(lo: float, hi: float, yref: str = "y", legend: bool = True) -> dict:
    return {"type": "rect", "xref": "paper", "yref": yref, "x0": 0, "x1": 1, "y0": lo, "y1": hi,
            "fillcolor": BAND, "opacity": 0.14, "line": {"width": 0}, "layer": "below",
            "name": "band", "showlegend": legend, "legendgroup": "band"}


# --------------------------------------------------------------------------- embedding

def _js_path() -> Path:
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        from dwqc_cli.results.report_data import ReportError
        raise ReportError("the plotly package is not installed",
                          fix="pip install plotly (a dwqc dependency: the report's plots)")
    return Path(list(spec.submodule_search_locations)[0]) / "package_data" / "plotly.min.js"


@lru_cache(maxsize=1)
def plotly_js() -> str:
    """plotly.min.js of the installed plotly package (read once per process)."""
    return _js_path().read_text(encoding="utf-8")


def csp_hash(script: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode() + "'"


@lru_cache(maxsize=1)
def _js_hash() -> str:
    return csp_hash(plotly_js())


def script_sources() -> str:
    """The CSP script-src of a report page: exactly its two inline scripts."""
    return f"{_js_hash()} {csp_hash(INIT_JS)}"


def json_text(obj: Any) -> str:
    """JSON safe inside a ``<script type="application/json">`` block (no ``</script>``, no
    HTML entities, no JS line separators)."""
    text = json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False)
    return (text.replace("&", "\\u0026").replace("<", "\\u003c").replace(">", "\\u003e")
            .replace("\u2028", "\\u2028").replace("\u2029", "\\u2029"))


def scripts() -> str:
    """The page's plotly.js, its plot configuration and the script that draws every figure
    (at the end of the body, after the figures' JSON blocks)."""
    return (f'<script type="application/json" id="dwqc-plot-config">{json_text(CONFIG)}</script>'
            f"<script>{plotly_js()}</script><script>{INIT_JS}</script>")
