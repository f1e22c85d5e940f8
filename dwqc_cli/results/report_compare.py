"""Comparison figures of several runs (matplotlib, Agg canvas), returned as PNG bytes: in-band
share per monitored node, chlorine per node, ω per zone. Time axes in hours, chlorine in mg/L."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import PercentFormatter

from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.report_plots import (COLORS, MAX_PANELS, _grid, _hour_ticks, _title, _ylim,
                                           png)
from dwqc_cli.results.story import natural_key


def compare_in_band(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """Dot plot: in-band share (%) per monitored node (rows, natural order), one marker per
    run; the axis starts just below the lowest share, so 97 % and 100 % are told apart."""
    nodes = list(dict.fromkeys(n for r in runs for n in (r.kpis.get("in_band_fraction") or {})))
    if not nodes:
        return None
    nodes = sorted(nodes, key=natural_key)
    vals = np.array([[(r.kpis.get("in_band_fraction") or {}).get(n, np.nan) for n in nodes]
                     for r in runs], dtype=float) * 100.0
    height = 0.28 * len(nodes) + 1.4
    fig = Figure(figsize=(9.5, height))
    ax = fig.add_subplot()
    y = np.arange(len(nodes))
    lowest = float(np.nanmin(vals)) if np.isfinite(vals).any() else 0.0
    left = max(0.0, min(95.0, np.floor((lowest - 1.0) / 5.0) * 5.0))
    ax.set_xlim(left, 100.8)
    ax.set_ylim(len(nodes) - 0.5, -0.5)
    for k, (row, lab) in enumerate(zip(vals, labels)):
        off = (k - (len(runs) - 1) / 2) * min(0.6 / max(len(runs), 1), 0.18)
        ax.scatter(row, y + off, s=34, color=COLORS[k % len(COLORS)], label=lab, zorder=3,
                   edgecolor="#ffffff", lw=0.6)
    ax.hlines(y, left, 100.8, colors="#e9ecef", lw=0.8, zorder=1)
    ax.axvline(99.0, color="#2b9348", lw=0.9, ls="--", zorder=2)
    ax.set_yticks(y, [f"node {n}" for n in nodes], fontsize=8)
    ax.xaxis.set_major_formatter(PercentFormatter(decimals=0))
    ax.set_xlabel("share of the evaluation window in band (dashed: 99 %)", fontsize=8)
    ax.tick_params(labelsize=8)
    _title(ax, "in-band share per monitored node, every run")
    ax.legend(fontsize=8, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.subplots_adjust(left=0.1, right=0.74, bottom=0.9 / height, top=1 - 0.4 / height)
    return png(fig)


def compare_chlorine(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """Per monitored node shared by the runs: every run's chlorine over the band."""
    common = [n for n in runs[0].monitored if all(n in r.monitored for r in runs[1:])]
    common = common[:MAX_PANELS]
    if not common:
        return None
    fig, axes = _grid(len(common))
    for j, (ax, node) in enumerate(zip(axes, common)):
        lo, hi = runs[0].band[node]
        ax.axhspan(lo, hi, color="#2a9d8f", alpha=0.12, lw=0)
        seen = []
        for k, (r, lab) in enumerate(zip(runs, labels)):
            y = r.chlorine.column(node)
            t = r.chlorine.t_h
            w0 = (r.kpis.get("evaluation_window_h") or [0.0])[0]
            seen.append(y[t >= min(w0, 0.25 * r.duration_h) - 1e-9])   # settled values
            ax.plot(t, y, lw=1.0, color=COLORS[k % len(COLORS)], label=lab if j == 0 else None)
        ax.set_ylim(*_ylim(lo, hi, np.concatenate(seen)))
        _hour_ticks(ax, max(r.duration_h for r in runs))
        _title(ax, f"node {node}", 9)
        ax.tick_params(labelsize=7)
    for ax in axes[-min(4, len(axes)):]:
        ax.set_xlabel("time (h)", fontsize=8)
    axes[0].set_ylabel("mg/L", fontsize=8)
    fig.legend(loc="upper center", ncol=min(len(runs), 5), fontsize=8, frameon=False)
    return png(fig)


def compare_omega(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """ω per zone for every run that has states.parquet (soft vs hard switching)."""
    have = [(r, lab) for r, lab in zip(runs, labels) if r.states is not None and not r.states.empty]
    if len(have) < 2:
        return None
    zones = list(dict.fromkeys(z for r, _ in have for z in r.states["zone"]))
    fig, axes = _grid(len(zones), ncols=2, w=5.5, h=2.2)
    for j, (ax, z) in enumerate(zip(axes, zones)):
        for k, (r, lab) in enumerate(have):
            d = r.states[r.states["zone"] == z]
            if not d.empty:
                ax.step(d["time_s"].to_numpy(float) / 3600.0, d["omega"].to_numpy(float),
                        where="post", lw=1.1, color=COLORS[k % len(COLORS)],
                        label=lab if j == 0 else None)
        _title(ax, f"zone {z}: ω", 9)
        _hour_ticks(ax, max(r.duration_h for r, _ in have))
        ax.set_ylim(-0.08, 1.08)
        ax.tick_params(labelsize=7)
    for ax in axes[-min(2, len(axes)):]:
        ax.set_xlabel("time (h)", fontsize=8)
    fig.legend(loc="upper center", ncol=min(len(have), 5), fontsize=8, frameon=False)
    return png(fig)
