"""Report figures (matplotlib, Agg canvas, no pyplot state), returned as PNG bytes.

Every function takes :class:`~dwqc_cli.results.report_data.RunData` and returns ``bytes`` or
None when the run has nothing to show. Time axes are in hours, chlorine in mg/L.
"""

from __future__ import annotations

import io
import math
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from dwqc_cli.results.report_data import RunData

DPI = 96
COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
          "#7f7f7f", "#bcbd22", "#17becf"]
STATE_COLORS = {"normal": "#b7e4c7", "disturbed": "#f4a261", "fault": "#f4a261",
                "recovering": "#a8dadc", "switching": "#90caf9", "emergency": "#e63946"}
FAULT_SHADE = "#999999"
MAX_PANELS = 48


def png(fig: Figure) -> bytes:
    """Render ``fig`` to PNG bytes."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, pil_kwargs={"compress_level": 3})
    return buf.getvalue()


def _title(ax, text: str, fontsize: float = 10) -> None:
    """A title as plain axes text: ``set_title`` makes matplotlib measure every tick label of
    the axes on each draw to place it (a third of the report's render time)."""
    ax.text(0.5, 1.015, text, transform=ax.transAxes, ha="center", va="bottom", fontsize=fontsize)


def _shade_faults(ax, run: RunData, label: bool = False) -> None:
    end = run.duration_h
    for k, f in enumerate(run.faults):
        ax.axvspan(f.start_h, f.end_h if f.end_h is not None else end, color=FAULT_SHADE,
                   alpha=0.15, lw=0, label=("fault" if label and k == 0 else None))


def _grid(n: int, ncols: int = 4, w: float = 3.3, h: float = 2.3,
          sharey: bool = False) -> tuple[Figure, list]:
    """``n`` small axes in rows of ``ncols`` sharing x (and y with ``sharey``); only the ``n``
    axes are made (axes are the costly part of a figure) and margins are fixed (no tight
    layout, which is slow)."""
    ncols = max(1, min(ncols, n))
    nrows = max(1, math.ceil(n / ncols))
    height = h * nrows + 0.7
    fig = Figure(figsize=(w * ncols, height))
    gs = fig.add_gridspec(nrows, ncols, left=0.06 if ncols > 1 else 0.12, right=0.98,
                          bottom=0.5 / height, top=1 - 0.55 / height,
                          wspace=0.12 if sharey else 0.28, hspace=0.35)
    axes: list = []
    for k in range(n):
        r, c = divmod(k, ncols)
        first = axes[0] if axes else None
        ax = fig.add_subplot(gs[r, c], sharex=first, sharey=first if sharey else None)
        # tick labels: x on the lowest axes of each column, y on the first column if shared
        ax.xaxis.set_tick_params(labelbottom=k >= n - ncols)
        if sharey and c > 0:
            ax.yaxis.set_tick_params(labelleft=False)
        ax.xaxis.set_major_locator(MaxNLocator(4, integer=True))
        ax.yaxis.set_major_locator(MaxNLocator(4))
        axes.append(ax)
    return fig, axes


def _layout(run: RunData) -> np.ndarray | None:
    """Node positions: the .inp coordinates, else a spring layout of the pipe graph."""
    net = run.network
    if net is None or net.n_nodes == 0:
        return None
    xy = np.asarray(net.coords, dtype=float)
    if np.isfinite(xy).all():
        return xy
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(range(net.n_nodes))
    g.add_edges_from(map(tuple, net.link_nodes.tolist()))
    fixed = [i for i in range(net.n_nodes) if np.isfinite(xy[i]).all()]
    pos0 = {i: xy[i] for i in fixed} if fixed else None
    pos = nx.spring_layout(g, pos=pos0, fixed=fixed or None, seed=0,
                           iterations=30 if net.n_nodes > 2000 else 100)
    return np.array([pos[i] for i in range(net.n_nodes)])


def network_map(run: RunData) -> bytes | None:
    """Links (faulted ones dashed red), zones (node colours), boosters (triangles), monitored
    nodes (circles), reservoirs and tanks (squares)."""
    net = run.network
    xy = _layout(run)
    if xy is None:
        return None
    n = net.n_nodes
    big = n > 500
    fig = Figure(figsize=(10, 7.0))
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.02, right=0.76, bottom=0.02, top=0.94)
    segs = xy[net.link_nodes]
    ok = np.isfinite(segs).all(axis=(1, 2))
    faulted = {f.link: f for f in run.faulted_links}
    fmask = np.array([lid in faulted for lid in net.link_ids])
    kinds = np.array(net.link_types)
    for kind, color, lw in (("pipe", "#8d99ae", 0.6 if big else 1.4), ("pump", "#6a4c93", 2.0),
                            ("valve", "#e76f51", 2.0)):
        m = ok & (kinds == kind) & ~fmask
        if m.any():
            ax.add_collection(LineCollection(segs[m], colors=color, linewidths=lw, zorder=1))
    handles = [Line2D([], [], color="#8d99ae", lw=1.4, label="pipe")]
    if (kinds == "pump").any():
        handles.append(Line2D([], [], color="#6a4c93", lw=2, label="pump"))
    if (kinds == "valve").any():
        handles.append(Line2D([], [], color="#e76f51", lw=2, label="valve"))
    if fmask.any():
        ax.add_collection(LineCollection(segs[fmask & ok], colors="#d62828", linewidths=3.0,
                                         linestyles="dashed", zorder=3))
        handles.append(Line2D([], [], color="#d62828", lw=3, ls="--", label="faulted link"))
        for j in np.flatnonzero(fmask & ok):
            mid = segs[j].mean(axis=0)
            ax.annotate(faulted[net.link_ids[j]].id, mid, color="#d62828", fontsize=8,
                        xytext=(3, 3), textcoords="offset points", zorder=6)
    index = {nid: i for i, nid in enumerate(net.node_ids)}
    zone_color: dict[str, str] = {}
    if run.zones:
        for k, (z, nodes) in enumerate(sorted(run.zones.items())):
            for x in nodes:
                zone_color.setdefault(x, COLORS[k % len(COLORS)])
            idx = [index[x] for x in nodes if x in index]
            if idx:
                c = COLORS[k % len(COLORS)]
                ax.scatter(xy[idx, 0], xy[idx, 1], s=6 if big else 30, color=c, alpha=0.55,
                           zorder=2, lw=0)
                handles.append(Patch(color=c, alpha=0.55, label=f"zone {z}"))
    else:
        ax.scatter(xy[:, 0], xy[:, 1], s=2 if big else 10, color="#adb5bd", zorder=2, lw=0)
    src = [i for i, t in enumerate(net.node_types) if t in ("reservoir", "tank")]
    if src:
        ax.scatter(xy[src, 0], xy[src, 1], marker="s", s=70, color="#264653", zorder=4)
        handles.append(Line2D([], [], marker="s", ls="", color="#264653", label="reservoir / tank"))
    failed_boosters = {f.node for f in run.faults if f.type == "booster_failure"}
    sensor_faults = {f.node for f in run.faults if f.type == "sensor_fault" and f.node}
    mon = [index[m] for m in run.monitored if m in index]
    boo = [index[b] for b in run.boosters if b in index]
    if mon:
        ax.scatter(xy[mon, 0], xy[mon, 1], marker="o", s=70, facecolor="#ffffff",
                   edgecolor="#1d3557", lw=2, zorder=5)
        handles.append(Line2D([], [], marker="o", ls="", mfc="#ffffff", mec="#1d3557", mew=2,
                              label="monitored node"))
    if boo:
        face = [zone_color.get(net.node_ids[i], "#2a9d8f") for i in boo]
        ax.scatter(xy[boo, 0], xy[boo, 1], marker="^", s=130, c=face, edgecolor="#1b4332",
                   zorder=5)
        handles.append(Line2D([], [], marker="^", ls="", color="#2a9d8f",
                              label="booster (zone colour)" if zone_color else "booster"))
    bad = [index[b] for b in failed_boosters | sensor_faults if b in index]
    if bad:
        ax.scatter(xy[bad, 0], xy[bad, 1], marker="x", s=140, color="#d62828", lw=2.5, zorder=6)
        handles.append(Line2D([], [], marker="x", ls="", color="#d62828", mew=2.5,
                              label="faulted booster / sensor"))
    if len(mon) + len(boo) <= 80:
        for i in sorted(set(mon) | set(boo)):
            ax.annotate(net.node_ids[i], xy[i], fontsize=7, xytext=(4, -9),
                        textcoords="offset points", zorder=7)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
    _title(ax, f"{net.path.name}: {net.n_nodes} nodes, {net.n_links} links")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              frameon=False)
    return png(fig)


def chlorine_panels(run: RunData) -> bytes | None:
    """Per monitored node: chlorine against the band (shaded) and the tightened band (dashed),
    the measured value where it differs, fault windows greyed (thesis Figs 6.22-6.31). The
    y range covers the band and the evaluation window's values (start-up transients may fall
    below it); dotted verticals mark the evaluation window."""
    ids = run.monitored[:MAX_PANELS]
    if not ids:
        return None
    same = len({run.band[n] for n in ids}) == 1
    fig, axes = _grid(len(ids), sharey=same)
    t = run.chlorine.t_h
    sz = run.safety_zone
    window = run.kpis.get("evaluation_window_h") or [0.0, run.duration_h]
    in_win = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    if not in_win.any():
        in_win[:] = True
    measured_labelled = False
    t_end = float(t[-1]) if len(t) else run.duration_h
    if same:
        lo0, hi0 = run.band[ids[0]]
        cols = [run.chlorine.ids.index(n) for n in ids]
        shared_ylim = _ylim(lo0, hi0, run.chlorine.values[np.ix_(in_win, cols)])
    for k, (ax, node) in enumerate(zip(axes, ids)):
        lo, hi = run.band[node]
        y = run.chlorine.column(node)
        # limits first and no autoscaling: each added artist would otherwise re-run the
        # (shared-axes) autoscale, the larger part of this figure's build time
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(*(shared_ylim if same else _ylim(lo, hi, y[in_win])))
        ax.set_autoscale_on(False)
        _shade_faults(ax, run, label=(k == 0))
        ax.axhspan(lo, hi, color="#2a9d8f", alpha=0.12, lw=0, label="band" if k == 0 else None)
        ax.hlines([lo, hi], 0.0, t_end, colors="#2a9d8f", lw=0.8)
        if sz > 0:
            ax.hlines([lo + sz, hi - sz], 0.0, t_end, colors="#2a9d8f", lw=0.8, linestyles="--",
                      label="tightened band" if k == 0 else None)
        if run.measured is not None and node in run.measured.ids:
            ym = run.measured.column(node)
            if np.nanmax(np.abs(ym - y), initial=0.0) > 1e-9:
                ax.plot(t, ym, color="#e76f51", lw=0.8, ls=":",
                        label=None if measured_labelled else "measured")
                measured_labelled = True
        ax.vlines(window, 0.0, 1.0, transform=ax.get_xaxis_transform(), colors="#6c757d",
                  lw=0.7, linestyles=":", label="evaluation window" if k == 0 else None)
        ax.plot(t, y, color="#1d3557", lw=1.1, label="chlorine" if k == 0 else None)
        _title(ax, f"node {node}", 9)
        ax.tick_params(labelsize=7)
    for ax in axes[-min(4, len(axes)):]:
        ax.set_xlabel("time (h)", fontsize=8)
    axes[0].set_ylabel("mg/L", fontsize=8)
    fig.legend(loc="upper center", ncol=6, fontsize=8, frameon=False)
    return png(fig)


def _ylim(lo: float, hi: float, y: np.ndarray) -> tuple[float, float]:
    """Show the band with half a band-width around it, and all finite values."""
    span = hi - lo
    finite = np.asarray(y, dtype=float)
    finite = finite[np.isfinite(finite)]
    ymin = min(lo - 0.5 * span, float(finite.min()) if finite.size else lo)
    ymax = max(hi + 0.5 * span, float(finite.max()) if finite.size else hi)
    return ymin - 0.02 * span, ymax + 0.02 * span


def booster_values(run: RunData) -> bytes | None:
    """Booster values over time (step-wise: each value holds over the step it starts)."""
    inj = run.injection
    if not inj.ids:
        return None
    fig = Figure(figsize=(11, 3.6))
    ax = fig.add_subplot()
    _shade_faults(ax, run, label=True)
    for k, b in enumerate(inj.ids):
        ax.step(inj.t_h, inj.values[:, k], where="post", lw=1.1, color=COLORS[k % len(COLORS)],
                label=f"booster {b}")
    finite = inj.values[np.isfinite(inj.values)]
    top = float(finite.max()) if finite.size else 1.0
    ax.set_ylim(min(0.0, float(finite.min()) if finite.size else 0.0), max(top * 1.15, 1e-3))
    ax.set_xlabel("time (h)")
    ax.set_ylabel("injection (mg/L; MASS: mg/min)")
    _title(ax, "booster values")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False,
              ncol=1 if len(inj.ids) <= 16 else 2)
    fig.subplots_adjust(left=0.07, right=0.84 if len(inj.ids) <= 16 else 0.76, bottom=0.15,
                        top=0.9)
    return png(fig)


def state_timeline(run: RunData) -> bytes | None:
    """Per zone: the operational state as coloured spans and omega (0..1) as a line."""
    df = run.states
    if df is None or df.empty:
        return None
    zones = list(dict.fromkeys(df["zone"]))
    fig = Figure(figsize=(11, 0.95 * len(zones) + 1.2))
    axes = fig.subplots(len(zones), 1, squeeze=False, sharex=True).ravel()
    states = list(dict.fromkeys(df["state"]))
    colors = {s: STATE_COLORS.get(s.lower(), COLORS[(k + 2) % len(COLORS)])
              for k, s in enumerate(states)}
    t_end = max(run.duration_h, float(df["time_s"].max()) / 3600.0)
    for ax, z in zip(axes, zones):
        d = df[df["zone"] == z]
        t = d["time_s"].to_numpy(float) / 3600.0
        st = d["state"].to_numpy()
        edges = np.append(t, t_end)
        start = 0
        for i in range(1, len(st) + 1):
            if i == len(st) or st[i] != st[start]:
                ax.axvspan(edges[start], edges[i], color=colors[st[start]], lw=0, alpha=0.9)
                start = i
        om = d["omega"].to_numpy(float)
        ax.step(t, om, where="post", color="#1d3557", lw=1.2)
        ax.set_ylim(-0.08, 1.08)
        ax.set_yticks([0, 1])
        ax.set_ylabel(f"zone {z}", rotation=0, ha="right", va="center", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("time (h)")
    _title(axes[0], "operational state (colour) and ω (line) per zone")
    handles = [Patch(color=colors[s], label=s) for s in states]
    handles.append(Line2D([], [], color="#1d3557", lw=1.2, label="ω"))
    fig.legend(handles=handles, loc="upper right", fontsize=8, frameon=False,
               ncol=min(len(handles), 6))
    height = 0.95 * len(zones) + 1.2
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.55 / height, top=1 - 0.6 / height,
                        hspace=0.15)
    return png(fig)


def cooperation_panel(run: RunData) -> bytes | None:
    """Distributed runs: cooperative sweeps per step and, where the run compared each step
    with the centralised QP (``cooperation.compare_centralized``), how much the agreed plan's
    cost lies above the centralised optimum (%), with the 1 % line."""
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
    height = 1.9 * n + 0.9
    fig = Figure(figsize=(11, height))
    axes = fig.subplots(n, 1, squeeze=False, sharex=True).ravel()
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.5 / height, top=1 - 0.5 / height,
                        hspace=0.35)
    ax = axes[0]
    ax.step(t, df["iterations"].to_numpy(float), where="post", color="#1d3557", lw=1.0)
    ax.set_ylabel("sweeps", fontsize=8)
    ax.set_ylim(0, float(df["iterations"].max()) + 1.0)
    ax.yaxis.set_major_locator(MaxNLocator(4, integer=True))
    _title(ax, "cooperation per control step")
    if has_cost:
        ax = axes[1]
        gap = 100.0 * (c[ok] / cc[ok] - 1.0)
        ax.plot(t[ok], np.maximum(gap, 1e-4), color="#e76f51", lw=0.9, marker=".", ms=2)
        ax.axhline(1.0, color="#6c757d", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_ylabel("cost above\ncentralised, %", fontsize=8)
        within = float(np.mean(gap <= 1.0))
        _title(ax, f"cost above the centralised optimum: within 1 % at {within:.3f} of "
                   f"{int(ok.sum())} steps, median {np.median(gap):.3f} %", 9)
    for a in axes:
        a.tick_params(labelsize=7)
    axes[-1].set_xlabel("time (h)", fontsize=8)
    return png(fig)


def compare_in_band(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """Grouped bars: share of evaluation steps in band per monitored node, one bar per run."""
    nodes = list(dict.fromkeys(n for r in runs for n in (r.kpis.get("in_band_fraction") or {})))
    if not nodes:
        return None
    fig = Figure(figsize=(max(8.0, 0.55 * len(nodes) * max(1, len(runs)) ** 0.5 + 2), 3.8))
    ax = fig.add_subplot()
    width = 0.8 / len(runs)
    x = np.arange(len(nodes))
    for k, (r, lab) in enumerate(zip(runs, labels)):
        frac = r.kpis.get("in_band_fraction") or {}
        vals = [frac.get(n, np.nan) for n in nodes]
        ax.bar(x - 0.4 + width * (k + 0.5), vals, width, color=COLORS[k % len(COLORS)], label=lab)
    ax.set_xticks(x, nodes, fontsize=8)
    ax.set_xlabel("monitored node")
    ax.set_ylabel("share of steps in band")
    ax.set_ylim(0, 1.05)
    _title(ax, "in-band share per monitored node (evaluation window)")
    ax.legend(fontsize=8, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.subplots_adjust(left=0.07, right=0.8, bottom=0.15, top=0.9)
    return png(fig)


def compare_chlorine(runs: Sequence[RunData], labels: Sequence[str]) -> bytes | None:
    """Per monitored node shared by the runs: every run's chlorine over the band."""
    common = [n for n in runs[0].monitored if all(n in r.monitored for r in runs[1:])]
    common = common[:MAX_PANELS]
    if not common:
        return None
    fig, axes = _grid(len(common))
    window = runs[0].kpis.get("evaluation_window_h") or [0.0, runs[0].duration_h]
    for j, (ax, node) in enumerate(zip(axes, common)):
        lo, hi = runs[0].band[node]
        ax.axhspan(lo, hi, color="#2a9d8f", alpha=0.12, lw=0)
        seen = []
        for k, (r, lab) in enumerate(zip(runs, labels)):
            y = r.chlorine.column(node)
            t = r.chlorine.t_h
            seen.append(y[(t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)])
            ax.plot(t, y, lw=1.0, color=COLORS[k % len(COLORS)], label=lab if j == 0 else None)
        ax.set_ylim(*_ylim(lo, hi, np.concatenate(seen)))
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
        ax.set_ylim(-0.08, 1.08)
        ax.tick_params(labelsize=7)
    for ax in axes[-min(2, len(axes)):]:
        ax.set_xlabel("time (h)", fontsize=8)
    fig.legend(loc="upper center", ncol=min(len(have), 5), fontsize=8, frameon=False)
    return png(fig)
