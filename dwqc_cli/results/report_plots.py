"""Report figures as SVG (our own small writer, :mod:`dwqc_cli.results.svg`; no plotting
library), returned as UTF-8 SVG bytes.

Every function takes :class:`~dwqc_cli.results.report_data.RunData` and returns ``bytes`` or
None when the run has nothing to show. Time axes are in hours (ticks every
:func:`hour_step` hours), chlorine in mg/L; sizes are SVG pixels (96 per inch). The network
map is in :mod:`dwqc_cli.results.report_map`.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from dwqc_cli.results import svg
from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.story import natural_key, percent

COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
          "#7f7f7f", "#bcbd22", "#17becf"]
STATE_COLORS = {"normal": "#b7e4c7", "disturbed": "#f4a261", "fault": "#f4a261",
                "recovering": "#a8dadc", "switching": "#90caf9", "emergency": "#e63946"}
FAULT_SHADE = "#e63946"
FAULT_ALPHA = 0.16
BAND = "#2a9d8f"
MAX_PANELS = 48
PX = 96.0            # px per inch
TICK = 9.3           # tick label size, px (7 pt)
LABEL = 10.7         # axis label and legend size, px (8 pt)
DASH = "5 3"
DOTTED = "1.5 2.5"

FAULT_KEY = ("rect", FAULT_SHADE, {"opacity": 0.3, "edge": FAULT_SHADE}, "fault window")


def hour_step(duration_h: float) -> float:
    """Major tick spacing of a time axis in hours: 6 h marks up to three days, then 12 h / 1 d."""
    return 6.0 if duration_h <= 72 else (12.0 if duration_h <= 144 else 24.0)


def hour_ticks(t_end: float) -> list[tuple[float, str]]:
    """Ticks of a time axis from 0 to ``t_end`` h every :func:`hour_step` hours."""
    return [(v, f"{v:g}") for v in svg.nice_ticks(0.0, t_end, step=hour_step(t_end))]


def value_ticks(lo: float, hi: float, n: int = 4, integer: bool = False) -> list[tuple[float, str]]:
    """About ``n`` intervals of a 1-2-5 step inside ``[lo, hi]`` (whole numbers with
    ``integer``), labelled with the decimals the step needs."""
    step = svg.nice_step(hi - lo, n)
    if integer:
        step = max(1.0, round(step))
    return [(v, svg.tick_label(v, step)) for v in svg.nice_ticks(lo, hi, step=step)]


def grid(n: int, ncols: int = 4, w: float = 3.3, h: float = 2.3, sharey: bool = False,
         left: float | None = None) -> tuple[float, float, list[tuple[float, float, float, float]]]:
    """``n`` panel boxes ``(left, top, width, height)`` px in rows of ``ncols`` cells of
    ``w`` x ``h`` inches, room above for the legend and titles and below for the time labels;
    the figure's width and height (px) first."""
    ncols = max(1, min(ncols, n))
    nrows = max(1, math.ceil(n / ncols))
    width, height = w * ncols * PX, (h * nrows + 0.7) * PX
    x0 = max(width * (left if left is not None else (0.06 if ncols > 1 else 0.12)), 60.0)
    x1, y0, y1 = width * 0.98, 0.55 * PX, height - 0.5 * PX
    wspace, hspace = (0.12 if sharey else 0.28), 0.35
    aw = (x1 - x0) / (ncols + (ncols - 1) * wspace)
    ah = (y1 - y0) / (nrows + (nrows - 1) * hspace)
    boxes = []
    for k in range(n):
        r, c = divmod(k, ncols)
        boxes.append((x0 + c * aw * (1 + wspace), y0 + r * ah * (1 + hspace), aw, ah))
    return width, height, boxes


def axes(k: int, box: tuple[float, float, float, float], xlim, ylim) -> svg.Axes:
    """Panel ``k`` in its pixel box with its data limits."""
    return svg.Axes(*box, float(xlim[0]), float(xlim[1]), float(ylim[0]), float(ylim[1]),
                    ident=f"p{k}")


def title(ax: svg.Axes, s: str, size: float = 11.3) -> str:
    """A panel title centred above the panel."""
    return svg.text(ax.left + ax.width / 2, ax.top - 4, s, size, "middle", cls="title")


def axis_labels(axs: Sequence[svg.Axes], ncols: int, xlabel: str | None,
                ylabel: str | None) -> list[str]:
    """``xlabel`` under the lowest panel of each column, ``ylabel`` left of the first."""
    out = []
    if xlabel:
        for ax in axs[-min(ncols, len(axs)):]:
            out.append(svg.text(ax.left + ax.width / 2, ax.top + ax.height + 29, xlabel,
                                LABEL, "middle"))
    if ylabel and axs:
        out.append(svg.vtext(max(axs[0].left - 40, 12.0), axs[0].top + axs[0].height / 2,
                             ylabel, LABEL))
    return out


def with_legend(parts: list[str], keys: Sequence[svg.Key], width: float, height: float,
                doc_title: str) -> bytes:
    """The figure with its legend centred on top, wrapped into rows on a narrow figure (the
    panels then move down by the extra rows)."""
    legend, rows = svg.legend_rows(keys, width / 2, 14, width - 16, LABEL)
    extra = 18.0 * (rows - 1)
    body = [f'<g transform="translate(0 {extra:g})">', *parts, "</g>"] if extra else parts
    return svg.document(width, height + extra, [legend, *body], doc_title)


def shade_faults(ax: svg.Axes, run: RunData) -> list[str]:
    """Fault windows: a red band with its edges drawn (visible at small sizes)."""
    out = []
    for f in run.faults:
        stop = f.end_h if f.end_h is not None else run.duration_h
        out.append(svg.vspan(ax, f.start_h, stop, FAULT_SHADE, FAULT_ALPHA, "fault"))
        out += [svg.vline(ax, x, FAULT_SHADE, 0.8, opacity=0.8) for x in (f.start_h, stop)]
    return out


def _after_fill(y: np.ndarray, low: float) -> np.ndarray:
    """Mask of the values from the first one at or above ``low`` on (all of them when the
    signal never gets there): the start-up fill before it is left out of the axis range, and
    so is nothing else."""
    reached = np.flatnonzero(np.asarray(y, dtype=float) >= low)
    mask = np.ones(len(y), dtype=bool)
    if reached.size:
        mask[:reached[0]] = False
    return mask


def _ylim(lo: float, hi: float, y: np.ndarray) -> tuple[float, float]:
    """The band with half a band-width around it, and every finite value."""
    span = hi - lo
    finite = np.asarray(y, dtype=float)
    finite = finite[np.isfinite(finite)]
    ymin = min(lo - 0.5 * span, float(finite.min()) if finite.size else lo)
    ymax = max(hi + 0.5 * span, float(finite.max()) if finite.size else hi)
    pad = 0.04 * (ymax - ymin)
    return ymin - pad, ymax + pad


def _chlorine_panel(ax: svg.Axes, run: RunData, node: str, early: np.ndarray,
                    flags: dict[str, bool]) -> list[str]:
    """One node's panel: fault windows, band, tightened band, baseline, measured value,
    evaluation window and the chlorine; ``flags`` records what was drawn (for the legend)."""
    lo, hi = run.band[node]
    sz = run.safety_zone
    t, y = run.chlorine.t_h, run.chlorine.column(node)
    data = shade_faults(ax, run)
    data.append(svg.hspan(ax, lo, hi, BAND, 0.14, "band"))
    data += [svg.hline(ax, v, BAND, 0.9, cls="band-edge") for v in (lo, hi)]
    if sz > 0:
        data += [svg.hline(ax, v, BAND, 0.9, DASH, cls="tightened") for v in (lo + sz, hi - sz)]
    base = run.baseline
    if base is not None and node in base.chlorine.ids:
        data.append(svg.polyline(ax, base.chlorine.t_h, base.chlorine.column(node), "#8d99ae",
                                 1.0, cls="baseline"))
        flags["baseline"] = True
    if run.measured is not None and node in run.measured.ids:
        ym = run.measured.column(node)
        if np.nanmax(np.abs(ym - y), initial=0.0) > 1e-9:
            data.append(svg.polyline(ax, t, ym, "#e76f51", 0.8, DOTTED, cls="measured"))
            flags["measured"] = True
    window = run.kpis.get("evaluation_window_h") or [0.0, run.duration_h]
    data += [svg.vline(ax, x, "#495057", 0.8, DOTTED, cls="window") for x in window]
    data.append(svg.polyline(ax, t, y, "#1d3557", 1.2, cls="chlorine"))
    out = [svg.clipped(ax, data)]
    if early.size and np.nanmin(early, initial=ax.y0) < ax.y0:
        out.append(svg.text(ax.left + 3, ax.top + ax.height - 4,
                            f"start-up from {np.nanmin(early):.2f}", 8.7, color="#6c757d"))
    share = run.kpis.get("in_band_fraction") or {}
    base_share = base.in_band_fraction if base is not None else {}
    head = f"node {node}: {percent(share.get(node), 1)} in band"
    if node in base_share:
        head += f" (uncontrolled {percent(base_share[node], 0)})"
    out.append(title(ax, head))
    return out


def chlorine_panels(run: RunData) -> bytes | None:
    """Per monitored node: chlorine (every value inside the axes but the start-up fill from
    0 mg/L before the band is first reached, marked in the corner) against the band (shaded)
    and the tightened band (dashed), the measured value where it differs, the uncontrolled
    baseline (grey) when the run has one, fault windows in red, the evaluation window's edges
    dotted; hour ticks every 6 h (thesis Figs 6.22-6.31)."""
    ids = run.monitored[:MAX_PANELS]
    if not ids:
        return None
    same = len({run.band[n] for n in ids}) == 1
    width, height, boxes = grid(len(ids), sharey=same, h=2.4)
    ncols = min(4, len(ids))
    t = run.chlorine.t_h
    t_end = float(t[-1]) if len(t) else run.duration_h
    filled = {n: _after_fill(run.chlorine.column(n), run.band[n][0]) for n in ids}
    if same:
        lo0, hi0 = run.band[ids[0]]
        shared = _ylim(lo0, hi0, np.concatenate([run.chlorine.column(n)[filled[n]] for n in ids]))
    parts: list[str] = []
    flags: dict[str, bool] = {}
    axs = []
    for k, (box, node) in enumerate(zip(boxes, ids)):
        lo, hi = run.band[node]
        y = run.chlorine.column(node)
        ax = axes(k, box, (0.0, t_end), shared if same else _ylim(lo, hi, y[filled[node]]))
        axs.append(ax)
        parts += _chlorine_panel(ax, run, node, y[~filled[node]], flags)
        parts.append(svg.frame(ax, hour_ticks(t_end), value_ticks(ax.y0, ax.y1), TICK,
                               xlabels=k >= len(ids) - ncols, ylabels=not same or k % ncols == 0))
    parts += axis_labels(axs, ncols, "time (h)", "chlorine, mg/L")
    keys = [FAULT_KEY] if run.faults else []
    keys.append(("rect", BAND, {"opacity": 0.25, "edge": BAND}, "band"))
    if run.safety_zone > 0:
        keys.append(("line", BAND, {"dash": DASH, "width": 1.2}, "tightened band"))
    if flags.get("baseline"):
        keys.append(("line", "#8d99ae", {"width": 1.2}, "uncontrolled"))
    if flags.get("measured"):
        keys.append(("line", "#e76f51", {"dash": DOTTED, "width": 1.2}, "measured"))
    keys.append(("line", "#495057", {"dash": DOTTED, "width": 1.0}, "evaluation window"))
    keys.append(("line", "#1d3557", {"width": 1.5}, "chlorine (controlled)"))
    return with_legend(parts, keys, width, height, f"{run.label}: chlorine at each monitored node")


def booster_values(run: RunData) -> bytes | None:
    """One small panel per booster: its value over time (step-wise: each value holds over the
    step it starts) against its bounds u_min / u_max (dashed), fault windows in red; the title
    gives the source type, the bounds and the chlorine injected."""
    inj = run.injection
    if not inj.ids:
        return None
    ids = list(inj.ids)[:MAX_PANELS]
    width, height, boxes = grid(len(ids), h=1.9)
    ncols = min(4, len(ids))
    t = inj.t_h
    t_end = float(t[-1]) if len(t) else run.duration_h
    kg = run.kpis.get("chlorine_injected_kg_per_booster") or {}
    zoneless = set(run.zoneless_boosters)
    parts: list[str] = []
    axs = []
    for k, (box, b) in enumerate(zip(boxes, ids)):
        u = inj.values[:, inj.ids.index(b)]
        lo, hi, kind = run.bounds.get(b, (0.0, float(np.nanmax(u, initial=1.0)), "SETPOINT"))
        unit = "mg/min" if kind == "MASS" else "mg/L"
        span = max(hi - lo, 1e-6)
        ax = axes(k, box, (0.0, t_end), (lo - 0.08 * span, hi + 0.08 * span))
        axs.append(ax)
        data = shade_faults(ax, run)
        data += [svg.hline(ax, v, "#6c757d", 0.9, DASH, cls="bound") for v in (lo, hi)]
        data.append(svg.polyline(ax, *svg.step_xy(t, u),
                                 "#1d3557" if b not in zoneless else "#8d99ae", 1.2,
                                 cls="injection"))
        parts.append(svg.clipped(ax, data))
        extra = f" · {kg[b]:.2f} kg" if b in kg else ""
        parts.append(title(ax, f"booster {b} · {kind} {lo:g}–{hi:g} {unit}{extra}", 10.7))
        if b in zoneless:
            parts.append(svg.text(ax.left + ax.width / 2, ax.top + 0.38 * ax.height,
                                  "no monitored node in the normal state", 10.0, "middle",
                                  color="#6c757d"))
        parts.append(svg.frame(ax, hour_ticks(t_end), value_ticks(ax.y0, ax.y1), TICK,
                               xlabels=k >= len(ids) - ncols))
    parts += axis_labels(axs, ncols, "time (h)", "injection")
    keys = [FAULT_KEY] if run.faults else []
    keys += [("line", "#6c757d", {"dash": DASH, "width": 1.2}, "bounds u_min, u_max"),
             ("line", "#1d3557", {"width": 1.5}, "injection")]
    return with_legend(parts, keys, width, height, f"{run.label}: booster values against bounds")


def _spans(ax: svg.Axes, edges: np.ndarray, st: np.ndarray, colors: dict[str, str]) -> list[str]:
    """Coloured spans of constant state between ``edges`` (h; one more than states)."""
    out = []
    start = 0
    for i in range(1, len(st) + 1):
        if i == len(st) or st[i] != st[start]:
            out.append(svg.vspan(ax, edges[start], edges[i], colors[st[start]], 0.9, "state"))
            start = i
    return out


def state_timeline(run: RunData) -> bytes | None:
    """Per zone: the operational state as coloured spans and omega (0..1) as a line."""
    df = run.states
    if df is None or df.empty:
        return None
    zones = sorted(dict.fromkeys(df["zone"]), key=natural_key)
    width, height = 11 * PX, (0.95 * len(zones) + 1.2) * PX
    top, bottom = 0.6 * PX, height - 0.55 * PX
    ah = (bottom - top) / (len(zones) + 0.15 * (len(zones) - 1))
    states = list(dict.fromkeys(df["state"]))
    colors = {s: STATE_COLORS.get(s.lower(), COLORS[(k + 2) % len(COLORS)])
              for k, s in enumerate(states)}
    t_end = max(run.duration_h, float(df["time_s"].max()) / 3600.0)
    parts: list[str] = []
    ax = None
    for j, z in enumerate(zones):
        box = (0.1 * width, top + j * ah * 1.15, 0.88 * width, ah)
        ax = axes(j, box, (0.0, t_end), (-0.08, 1.08))
        d = df[df["zone"] == z]
        t = d["time_s"].to_numpy(float) / 3600.0
        data = _spans(ax, np.append(t, t_end), d["state"].to_numpy(), colors)
        data.append(svg.polyline(ax, *svg.step_xy(t, d["omega"].to_numpy(float)), "#1d3557",
                                 1.2, cls="omega"))
        parts.append(svg.clipped(ax, data))
        parts.append(svg.frame(ax, hour_ticks(t_end), [(0.0, "0"), (1.0, "1")], TICK,
                               xlabels=j == len(zones) - 1))
        parts.append(svg.text(ax.left - 18, ax.top + ax.height / 2, f"zone {z}", LABEL, "end",
                              middle=True))
        if j == 0:
            parts.append(title(ax, "operational state (colour) and ω (line) per zone", 13.3))
    parts.append(svg.text(ax.left + ax.width / 2, ax.top + ax.height + 30, "time (h)", 12.0,
                          "middle"))
    keys = [("rect", colors[s], {"opacity": 0.9}, s) for s in states]
    keys.append(("line", "#1d3557", {"width": 1.5}, "ω"))
    parts.append(svg.legend_row(keys, 0.98 * width, 13, LABEL, align="end"))
    return svg.document(width, height, parts, f"{run.label}: operational state and ω per zone")


def _decade_ticks(lo: int, hi: int) -> list[tuple[float, str]]:
    """Ticks of a log10 axis at whole decades ``lo``..``hi`` (every other past six)."""
    every = 1 if hi - lo <= 6 else 2
    return [(float(k), f"{10.0 ** k:g}") for k in range(lo, hi + 1, every)]


def cooperation_panel(run: RunData) -> bytes | None:
    """Distributed runs: cooperative sweeps per step and, where the run compared each step
    with the centralised QP (``cooperation.compare_centralized``), how much the agreed plan's
    cost lies above the centralised optimum (%, log scale), with the 1 % line."""
    df = run.cooperation
    if df is None or df.empty:
        return None
    t = df["time_s"].to_numpy(float) / 3600.0
    has_cost = {"cost", "cost_centralized"} <= set(df.columns)
    if has_cost:
        c, cc = df["cost"].to_numpy(float), df["cost_centralized"].to_numpy(float)
        ok = np.isfinite(c) & np.isfinite(cc) & (cc > 0)
        has_cost = bool(ok.any())
    n = 2 if has_cost else 1
    width, height = 11 * PX, (1.9 * n + 0.9) * PX
    top, bottom = 0.5 * PX, height - 0.5 * PX
    ah = (bottom - top) / (n + 0.35 * (n - 1))
    t_end = max(float(t[-1]) if t.size else 0.0, run.duration_h)
    it = df["iterations"].to_numpy(float)
    ax = axes(0, (0.08 * width, top, 0.9 * width, ah), (0.0, t_end),
              (0.0, float(np.nanmax(it)) + 1.0))
    parts = [svg.clipped(ax, [svg.polyline(ax, *svg.step_xy(t, it), "#1d3557", 1.2,
                                           cls="sweeps")]),
             svg.frame(ax, hour_ticks(t_end), value_ticks(ax.y0, ax.y1, 4, integer=True), TICK,
                       xlabels=not has_cost),
             svg.vtext(ax.left - 40, ax.top + ah / 2, "sweeps", LABEL),
             title(ax, "cooperation per control step", 13.3)]
    if has_cost:
        gap = 100.0 * (c[ok] / cc[ok] - 1.0)
        lg = np.log10(np.maximum(gap, 1e-4))
        lo, hi = math.floor(min(float(lg.min()), 0.0)), math.ceil(max(float(lg.max()), 0.0))
        hi = hi if hi > lo else lo + 1
        ax = axes(1, (0.08 * width, top + 1.35 * ah, 0.9 * width, ah), (0.0, t_end),
                  (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo)))
        px, py = ax.sx(t[ok]), ax.sy(lg)
        dots = "".join(f"M{svg.f1(a)} {svg.f1(b)}h0" for a, b in zip(px.tolist(), py.tolist()))
        parts += [svg.clipped(ax, [svg.hline(ax, 0.0, "#6c757d", 0.8, DASH, cls="one-percent"),
                                   svg.polyline(ax, t[ok], lg, "#e76f51", 0.9, cls="gap"),
                                   f'<path d="{dots}" stroke="#e76f51" stroke-width="2.6" '
                                   'stroke-linecap="round" fill="none"/>']),
                  svg.frame(ax, hour_ticks(t_end), _decade_ticks(lo, hi), TICK),
                  svg.vtext(ax.left - 40, ax.top + ah / 2, "above centralised, %", LABEL)]
        within = float(np.mean(gap <= 1.0))
        parts.append(title(ax, f"cost above the centralised optimum: within 1 % at {within:.3f}"
                               f" of {int(ok.sum())} steps, median {np.median(gap):.3f} %", 12.0))
    parts.append(svg.text(ax.left + ax.width / 2, ax.top + ah + 29, "time (h)", LABEL, "middle"))
    return svg.document(width, height, parts, f"{run.label}: distributed cooperation")
