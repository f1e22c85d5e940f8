"""Report figures (matplotlib, Agg canvas, no pyplot state), returned as PNG bytes.

Every function takes :class:`~dwqc_cli.results.report_data.RunData` and returns ``bytes`` or
None when the run has nothing to show. Time axes are in hours, chlorine in mg/L.
"""

from __future__ import annotations

import io
import math

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator, MultipleLocator

from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.story import natural_key, percent

DPI = 96
COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
          "#7f7f7f", "#bcbd22", "#17becf"]
STATE_COLORS = {"normal": "#b7e4c7", "disturbed": "#f4a261", "fault": "#f4a261",
                "recovering": "#a8dadc", "switching": "#90caf9", "emergency": "#e63946"}
FAULT_SHADE = "#e63946"
FAULT_ALPHA = 0.16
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


def hour_step(duration_h: float) -> float:
    """Major tick spacing of a time axis in hours: 6 h marks up to three days, then 12 h / 1 d."""
    return 6.0 if duration_h <= 72 else (12.0 if duration_h <= 144 else 24.0)


def _hour_ticks(ax, duration_h: float) -> None:
    ax.xaxis.set_major_locator(MultipleLocator(hour_step(duration_h)))


def _shade_faults(ax, run: RunData, label: bool = False) -> None:
    """Fault windows: a red band with its edges drawn (visible at small sizes)."""
    end = run.duration_h
    for k, f in enumerate(run.faults):
        stop = f.end_h if f.end_h is not None else end
        ax.axvspan(f.start_h, stop, color=FAULT_SHADE, alpha=FAULT_ALPHA, lw=0,
                   label=("fault window" if label and k == 0 else None))
        ax.vlines([f.start_h, stop], 0.0, 1.0, transform=ax.get_xaxis_transform(),
                  colors=FAULT_SHADE, lw=0.8, alpha=0.8)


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


def _map_links(ax, run: RunData, xy: np.ndarray, big: bool) -> list:
    """Pipes, pumps and valves; critical pipes orange, faulted links dashed red; legend
    handles."""
    net = run.network
    segs = xy[net.link_nodes]
    ok = np.isfinite(segs).all(axis=(1, 2))
    faulted = {f.link: f for f in run.faulted_links}
    fmask = np.array([lid in faulted for lid in net.link_ids])
    critical = {str(c.get("link")): c for c in run.critical_pipes}
    cmask = np.array([lid in critical for lid in net.link_ids]) & ~fmask
    kinds = np.array(net.link_types)
    handles: list = []
    for kind, color, lw in (("pipe", "#8d99ae", 0.6 if big else 1.3), ("pump", "#6a4c93", 2.2),
                            ("valve", "#e76f51", 2.2)):
        m = ok & (kinds == kind) & ~fmask & ~cmask
        if m.any():
            ax.add_collection(LineCollection(segs[m], colors=color, linewidths=lw, zorder=1))
            handles.append(Line2D([], [], color=color, lw=lw + 0.4, label=kind))
    if cmask.any():
        ax.add_collection(LineCollection(segs[cmask & ok], colors="#f4a261", linewidths=4.0,
                                         zorder=2))
        for j in np.flatnonzero(cmask & ok):
            ax.annotate(f"pipe {net.link_ids[j]}", segs[j].mean(axis=0), color="#b35c00",
                        fontsize=7.5, xytext=(3, 3), textcoords="offset points", zorder=6)
        handles.append(Line2D([], [], color="#f4a261", lw=4, label="critical pipe (its loss "
                              "cuts a booster off)"))
    if fmask.any():
        ax.add_collection(LineCollection(segs[fmask & ok], colors="#d62828", linewidths=3.0,
                                         linestyles="dashed", zorder=3))
        handles.append(Line2D([], [], color="#d62828", lw=3, ls="--", label="faulted link"))
        for j in np.flatnonzero(fmask & ok):
            ax.annotate(faulted[net.link_ids[j]].id, segs[j].mean(axis=0), color="#d62828",
                        fontsize=8, fontweight="bold", xytext=(3, 3), textcoords="offset points",
                        zorder=6)
    return handles


def _map_nodes(fig, ax, run: RunData, xy: np.ndarray, big: bool) -> list:
    """Reservoirs and tanks, monitored nodes (fill: in-band share, ring: zone), boosters
    (zone colour; hollow: controls no monitored node), faulted boosters and sensors, zone
    patches and labels; legend handles."""
    net = run.network
    handles: list = []
    index = {nid: i for i, nid in enumerate(net.node_ids)}
    ax.scatter(xy[:, 0], xy[:, 1], s=2 if big else 8, color="#adb5bd", zorder=2, lw=0)
    src = [i for i, t in enumerate(net.node_types) if t in ("reservoir", "tank")]
    if src:
        ax.scatter(xy[src, 0], xy[src, 1], marker="s", s=70, color="#264653", zorder=4)
        handles.append(Line2D([], [], marker="s", ls="", color="#264653", label="reservoir / tank"))
    # zones: each booster's colour, on its triangle and as a ring around the nodes it controls
    zone_color: dict[str, str] = {}
    zone_of_node: dict[str, str] = {}
    for k, (z, nodes) in enumerate(sorted((run.zones or {}).items(), key=lambda kv: natural_key(kv[0]))):
        if not nodes:
            continue
        zone_color[z] = COLORS[k % len(COLORS)]
        for x in nodes:
            zone_of_node.setdefault(x, z)
    mon = [m for m in run.monitored if m in index]
    share = run.kpis.get("in_band_fraction") or {}
    if mon:
        mi = [index[m] for m in mon]
        rings = [zone_color.get(zone_of_node.get(m, ""), "#1d3557") for m in mon]
        ax.scatter(xy[mi, 0], xy[mi, 1], marker="o", s=260, facecolor="none", edgecolor=rings,
                   lw=3.0, zorder=5)
        cmap = ListedColormap(["#c1121f", "#f4a261", "#2b9348"])
        norm = BoundaryNorm([0.0, 0.9, 0.99, 1.0001], cmap.N)
        vals = np.array([share.get(m, np.nan) for m in mon], dtype=float)
        sc = ax.scatter(xy[mi, 0], xy[mi, 1], marker="o", s=110, c=vals, cmap=cmap, norm=norm,
                        edgecolor="#ffffff", lw=1.0, zorder=6)
        cax = fig.add_axes((0.72, 0.08, 0.015, 0.25))
        cb = fig.colorbar(sc, cax=cax, ticks=[0.45, 0.945, 0.995])
        cb.ax.set_yticklabels(["< 90 %", "90–99 %", "≥ 99 %"], fontsize=8)
        cb.ax.set_title("in band", fontsize=8, loc="left")
        handles.append(Line2D([], [], marker="o", ls="", mfc="#2b9348", mec="#1d3557", mew=2.5,
                              ms=9, label="monitored node (fill: in-band share, ring: zone)"))
    boo = [b for b in run.boosters if b in index]
    zoneless = set(run.zoneless_boosters)
    with_zone = [b for b in boo if b not in zoneless]
    if with_zone:
        bi = [index[b] for b in with_zone]
        face = [zone_color.get(b, "#2a9d8f") for b in with_zone]
        ax.scatter(xy[bi, 0], xy[bi, 1], marker="^", s=150, c=face, edgecolor="#1b4332",
                   lw=1.2, zorder=7)
        handles.append(Line2D([], [], marker="^", ls="", mfc="#2a9d8f", mec="#1b4332", ms=10,
                              label="booster (colour: its zone)" if zone_color else "booster"))
    free = [b for b in boo if b in zoneless]
    if free:
        bi = [index[b] for b in free]
        ax.scatter(xy[bi, 0], xy[bi, 1], marker="^", s=150, facecolor="#ffffff",
                   edgecolor="#6c757d", lw=1.8, zorder=7)
        handles.append(Line2D([], [], marker="^", ls="", mfc="#ffffff", mec="#6c757d", mew=1.8,
                              ms=10, label="booster controlling no monitored node\n(normal state)"))
    failed_boosters = {f.node for f in run.faults if f.type == "booster_failure"}
    sensor_faults = {f.node for f in run.faults if f.type == "sensor_fault" and f.node}
    bad = [index[b] for b in failed_boosters | sensor_faults if b in index]
    if bad:
        ax.scatter(xy[bad, 0], xy[bad, 1], marker="x", s=160, color="#d62828", lw=2.5, zorder=8)
        handles.append(Line2D([], [], marker="x", ls="", color="#d62828", mew=2.5,
                              label="faulted booster / sensor"))
    if zone_color:
        for z, c in zone_color.items():
            handles.append(Patch(color=c, label=f"zone of booster {z}"))
    labelled = set(mon) | set(boo)
    if len(labelled) <= 80:
        for x in sorted(labelled, key=natural_key):
            ax.annotate(x, xy[index[x]], fontsize=7.5, xytext=(6, -11),
                        textcoords="offset points", zorder=9)
    return handles


def network_map(run: RunData) -> bytes | None:
    """The network with its monitored nodes coloured by their in-band share over the
    evaluation window (red < 90 % < amber < 99 % < green), each ringed in its zone's colour;
    boosters as triangles (zone colour; hollow grey: a booster that controls no monitored
    node), critical pipes (their loss cuts a booster off) orange, faulted links dashed red,
    reservoirs and tanks as squares. Every marker kind is in the legend."""
    net = run.network
    xy = _layout(run)
    if xy is None:
        return None
    big = net.n_nodes > 500
    fig = Figure(figsize=(11, 7.0))
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.01, right=0.70, bottom=0.02, top=0.94)
    handles = _map_links(ax, run, xy, big)
    handles += _map_nodes(fig, ax, run, xy, big)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
    for side in ax.spines.values():
        side.set_visible(False)
    _title(ax, f"{net.path.name}: {net.n_nodes} nodes, {net.n_links} links — monitored nodes "
               "coloured by their in-band share", 10)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              frameon=False)
    return png(fig)


def chlorine_panels(run: RunData) -> bytes | None:
    """Per monitored node: chlorine (every value inside the axes but the start-up fill from
    0 mg/L before the band is first reached, marked in the corner) against the band (shaded) and the tightened band (dashed), the measured value where it differs, the
    uncontrolled baseline (grey) when the run has one, fault windows in red, the evaluation
    window's edges dotted; hour ticks every 6 h (thesis Figs 6.22-6.31)."""
    ids = run.monitored[:MAX_PANELS]
    if not ids:
        return None
    same = len({run.band[n] for n in ids}) == 1
    fig, axes = _grid(len(ids), sharey=same, h=2.4)
    t = run.chlorine.t_h
    sz = run.safety_zone
    window = run.kpis.get("evaluation_window_h") or [0.0, run.duration_h]
    share = run.kpis.get("in_band_fraction") or {}
    base = run.baseline
    base_share = base.in_band_fraction if base is not None else {}
    measured_labelled = False
    t_end = float(t[-1]) if len(t) else run.duration_h
    # every value is inside the axes (spikes too) except the start-up fill from 0 before the
    # chlorine first reaches the band, which is marked in the corner instead of scaled
    filled = {n: _after_fill(run.chlorine.column(n), run.band[n][0]) for n in ids}
    if same:
        lo0, hi0 = run.band[ids[0]]
        shared_ylim = _ylim(lo0, hi0, np.concatenate([run.chlorine.column(n)[filled[n]]
                                                      for n in ids]))
    for k, (ax, node) in enumerate(zip(axes, ids)):
        lo, hi = run.band[node]
        y = run.chlorine.column(node)
        # limits first and no autoscaling: each added artist would otherwise re-run the
        # (shared-axes) autoscale, the larger part of this figure's build time
        ax.set_xlim(0.0, t_end)
        ylim = shared_ylim if same else _ylim(lo, hi, y[filled[node]])
        ax.set_ylim(*ylim)
        ax.set_autoscale_on(False)
        early = y[~filled[node]]
        if early.size and np.nanmin(early, initial=ylim[0]) < ylim[0]:
            ax.annotate(f"start-up from {np.nanmin(early):.2f}", (0.01, 0.03),
                        xycoords="axes fraction", fontsize=6.5, color="#6c757d")
        _hour_ticks(ax, t_end)
        _shade_faults(ax, run, label=(k == 0))
        ax.axhspan(lo, hi, color="#2a9d8f", alpha=0.14, lw=0, label="band" if k == 0 else None)
        ax.hlines([lo, hi], 0.0, t_end, colors="#2a9d8f", lw=0.9)
        if sz > 0:
            ax.hlines([lo + sz, hi - sz], 0.0, t_end, colors="#2a9d8f", lw=0.9, linestyles="--",
                      label="tightened band" if k == 0 else None)
        if base is not None and node in base.chlorine.ids:
            ax.plot(base.chlorine.t_h, base.chlorine.column(node), color="#8d99ae", lw=1.0,
                    label="uncontrolled" if k == 0 else None, zorder=2)
        if run.measured is not None and node in run.measured.ids:
            ym = run.measured.column(node)
            if np.nanmax(np.abs(ym - y), initial=0.0) > 1e-9:
                ax.plot(t, ym, color="#e76f51", lw=0.8, ls=":",
                        label=None if measured_labelled else "measured")
                measured_labelled = True
        ax.vlines(window, 0.0, 1.0, transform=ax.get_xaxis_transform(), colors="#495057",
                  lw=0.8, linestyles=":", label="evaluation window" if k == 0 else None)
        ax.plot(t, y, color="#1d3557", lw=1.2, label="chlorine (controlled)" if k == 0 else None,
                zorder=3)
        title = f"node {node}: {percent(share.get(node), 1)} in band"
        if node in base_share:
            title += f" (uncontrolled {percent(base_share[node], 0)})"
        _title(ax, title, 8.5)
        ax.tick_params(labelsize=7)
    for ax in axes[-min(4, len(axes)):]:
        ax.set_xlabel("time (h)", fontsize=8)
    axes[0].set_ylabel("chlorine, mg/L", fontsize=8)
    fig.legend(loc="upper center", ncol=7, fontsize=8, frameon=False)
    return png(fig)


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


def booster_values(run: RunData) -> bytes | None:
    """One small panel per booster: its value over time (step-wise: each value holds over the
    step it starts) against its bounds u_min / u_max (dashed), fault windows in red; the title
    gives the source type, the bounds and the chlorine injected."""
    inj = run.injection
    if not inj.ids:
        return None
    ids = list(inj.ids)[:MAX_PANELS]
    fig, axes = _grid(len(ids), h=1.9)
    t = inj.t_h
    t_end = float(t[-1]) if len(t) else run.duration_h
    bounds = run.bounds
    kg = run.kpis.get("chlorine_injected_kg_per_booster") or {}
    zoneless = set(run.zoneless_boosters)
    for k, (ax, b) in enumerate(zip(axes, ids)):
        u = inj.values[:, inj.ids.index(b)]
        lo, hi, kind = bounds.get(b, (0.0, float(np.nanmax(u, initial=1.0)), "SETPOINT"))
        unit = "mg/min" if kind == "MASS" else "mg/L"
        span = max(hi - lo, 1e-6)
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(lo - 0.08 * span, hi + 0.08 * span)
        ax.set_autoscale_on(False)
        _hour_ticks(ax, t_end)
        _shade_faults(ax, run, label=(k == 0))
        ax.hlines([lo, hi], 0.0, t_end, colors="#6c757d", lw=0.9, linestyles="--",
                  label="bounds u_min, u_max" if k == 0 else None)
        ax.step(t, u, where="post", lw=1.2, color="#1d3557" if b not in zoneless else "#8d99ae",
                label="injection" if k == 0 else None)
        extra = f" · {kg[b]:.2f} kg" if b in kg else ""
        _title(ax, f"booster {b} · {kind} {lo:g}–{hi:g} {unit}{extra}", 8)
        if b in zoneless:
            ax.text(0.5, 0.62, "no monitored node in the normal state", transform=ax.transAxes,
                    ha="center", fontsize=7.5, color="#6c757d")
        ax.tick_params(labelsize=7)
    for ax in axes[-min(4, len(axes)):]:
        ax.set_xlabel("time (h)", fontsize=8)
    axes[0].set_ylabel("injection", fontsize=8)
    fig.legend(loc="upper center", ncol=4, fontsize=8, frameon=False)
    return png(fig)


def state_timeline(run: RunData) -> bytes | None:
    """Per zone: the operational state as coloured spans and omega (0..1) as a line."""
    df = run.states
    if df is None or df.empty:
        return None
    zones = sorted(dict.fromkeys(df["zone"]), key=natural_key)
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
        ax.set_xlim(0.0, t_end)
        ax.set_yticks([0, 1])
        ax.set_ylabel(f"zone {z}", rotation=0, ha="right", va="center", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("time (h)")
    _hour_ticks(axes[-1], t_end)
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
    t_end = max(float(t[-1]) if t.size else 0.0, run.duration_h)
    axes[-1].set_xlim(0.0, t_end)
    _hour_ticks(axes[-1], t_end)
    axes[-1].set_xlabel("time (h)", fontsize=8)
    return png(fig)
