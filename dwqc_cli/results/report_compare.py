"""Comparison figures of several runs as SVG (:mod:`dwqc_cli.results.svg`), returned as
UTF-8 SVG bytes: in-band share per monitored node, chlorine per node, ω per zone. Time axes in
hours, chlorine in mg/L, sizes in SVG pixels."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dwqc_cli.results import svg
from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.report_plots import (BAND, COLORS, DASH, LABEL, MAX_PANELS, PX, TICK,
                                           axes, axis_labels, grid, hour_ticks, title,
                                           value_ticks, with_legend, _ylim)
from dwqc_cli.results.story import natural_key


def _run_keys(labels: Sequence[str], kind: str = "line") -> list[svg.Key]:
    """One legend key per run in its colour (a line, or a marker ``kind``)."""
    opt = {"width": 2.0} if kind == "line" else {"edge": "#ffffff", "width": 0.8}
    return [(kind, COLORS[k % len(COLORS)], opt, lab) for k, lab in enumerate(labels)]


def compare_in_band(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """Dot plot: in-band share (%) per monitored node (rows, natural order), one marker per
    run; the axis starts just below the lowest share, so 97 % and 100 % are told apart."""
    nodes = list(dict.fromkeys(n for r in runs for n in (r.kpis.get("in_band_fraction") or {})))
    if not nodes:
        return None
    nodes = sorted(nodes, key=natural_key)
    vals = np.array([[(r.kpis.get("in_band_fraction") or {}).get(n, np.nan) for n in nodes]
                     for r in runs], dtype=float) * 100.0
    width, height = 9.5 * PX, (0.28 * len(nodes) + 1.4) * PX
    lowest = float(np.nanmin(vals)) if np.isfinite(vals).any() else 0.0
    left = max(0.0, min(95.0, np.floor((lowest - 1.0) / 5.0) * 5.0))
    box = (0.1 * width, 0.4 * PX, 0.64 * width, height - 1.3 * PX)
    # rows top to bottom: y runs from len(nodes) - 0.5 (bottom) up to -0.5 (top)
    ax = svg.Axes(*box, left, 100.8, len(nodes) - 0.5, -0.5, ident="p0")
    y = np.arange(len(nodes), dtype=float)
    data = [f'<path d="{"".join(f"M{svg.f1(ax.left)} {svg.f1(v)}h{svg.f1(ax.width)}" for v in ax.sy(y).tolist())}" '
            'stroke="#e9ecef" stroke-width="1" fill="none"/>',
            svg.vline(ax, 99.0, "#2b9348", 0.9, DASH, cls="ninety-nine")]
    for k, row in enumerate(vals):
        off = (k - (len(runs) - 1) / 2) * min(0.6 / max(len(runs), 1), 0.18)
        color = COLORS[k % len(COLORS)]
        data += [svg.marker("o", float(ax.sx(v)), float(ax.sy(j + off)), 4.2, color, "#ffffff",
                            0.8, cls=f"run{k}") for j, v in enumerate(row) if np.isfinite(v)]
    xt = [(v, f"{v:g} %") for v in svg.nice_ticks(left, 100.8, 5)]
    parts = [svg.clipped(ax, data),
             svg.frame(ax, xt, [(float(j), f"node {n}") for j, n in enumerate(nodes)], LABEL),
             svg.text(ax.left + ax.width / 2, ax.top + ax.height + 32,
                      "share of the evaluation window in band (dashed: 99 %)", LABEL, "middle"),
             title(ax, "in-band share per monitored node, every run", 13.3),
             svg.legend_column(_run_keys(labels, "o"), ax.left + ax.width + 10, ax.top + 8, LABEL)[0]]
    return svg.document(width, height, parts, "in-band share per monitored node, every run")


def compare_chlorine(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """Per monitored node shared by the runs: every run's chlorine over the band."""
    common = [n for n in runs[0].monitored if all(n in r.monitored for r in runs[1:])]
    common = common[:MAX_PANELS]
    if not common:
        return None
    width, height, boxes = grid(len(common))
    t_end = max(r.duration_h for r in runs)
    parts: list[str] = []
    axs = []
    for j, (box, node) in enumerate(zip(boxes, common)):
        lo, hi = runs[0].band[node]
        seen = []
        for r in runs:
            y, t = r.chlorine.column(node), r.chlorine.t_h
            w0 = (r.kpis.get("evaluation_window_h") or [0.0])[0]
            seen.append(y[t >= min(w0, 0.25 * r.duration_h) - 1e-9])   # settled values
        ax = axes(j, box, (0.0, t_end), _ylim(lo, hi, np.concatenate(seen)))
        axs.append(ax)
        data = [svg.hspan(ax, lo, hi, BAND, 0.12, "band")]
        data += [svg.polyline(ax, r.chlorine.t_h, r.chlorine.column(node),
                              COLORS[k % len(COLORS)], 1.0, cls=f"run{k}")
                 for k, r in enumerate(runs)]
        parts += [svg.clipped(ax, data), title(ax, f"node {node}", 12.0),
                  svg.frame(ax, hour_ticks(t_end), value_ticks(ax.y0, ax.y1), TICK,
                            xlabels=j >= len(common) - min(4, len(common)))]
    parts += axis_labels(axs, min(4, len(common)), "time (h)", "mg/L")
    return with_legend(parts, _run_keys(labels[:len(runs)]), width, height,
                       "chlorine per monitored node, every run")


def compare_omega(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """ω per zone for every run that has states.parquet (soft vs hard switching)."""
    have = [(r, lab) for r, lab in zip(runs, labels) if r.states is not None and not r.states.empty]
    if len(have) < 2:
        return None
    zones = list(dict.fromkeys(z for r, _ in have for z in r.states["zone"]))
    width, height, boxes = grid(len(zones), ncols=2, w=5.5, h=2.2)
    t_end = max(r.duration_h for r, _ in have)
    parts: list[str] = []
    axs = []
    for j, (box, z) in enumerate(zip(boxes, zones)):
        ax = axes(j, box, (0.0, t_end), (-0.08, 1.08))
        axs.append(ax)
        data = []
        for k, (r, _) in enumerate(have):
            d = r.states[r.states["zone"] == z]
            if not d.empty:
                data.append(svg.polyline(ax, *svg.step_xy(d["time_s"].to_numpy(float) / 3600.0,
                                                          d["omega"].to_numpy(float)),
                                         COLORS[k % len(COLORS)], 1.1, cls=f"run{k}"))
        parts += [svg.clipped(ax, data), title(ax, f"zone {z}: ω", 12.0),
                  svg.frame(ax, hour_ticks(t_end), [(0.0, "0"), (0.5, "0.5"), (1.0, "1")], TICK,
                            xlabels=j >= len(zones) - min(2, len(zones)))]
    parts += axis_labels(axs, min(2, len(zones)), "time (h)", None)
    return with_legend(parts, _run_keys([lab for _, lab in have]), width, height,
                       "ω per zone, every run with states")
