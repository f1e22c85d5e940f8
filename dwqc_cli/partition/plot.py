"""Network map of a partition (matplotlib Agg, no pyplot state): zones coloured, boosters and
monitored nodes marked, faulted links dashed. Written as PNG and SVG."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_svg import FigureCanvasSVG
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from dwqc_cli.partition.zones import StatePartition, faulted_links
from dwqc_cli.plant import Network

_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
            "#17becf", "#bcbd22", "#7f7f7f"]


def _figure(net: Network, sp: StatePartition, lost: set[str]) -> Figure:
    xy = np.asarray(net.coords, dtype=float)
    fig = Figure(figsize=(9, 7))
    ax = fig.add_subplot(111)
    ok = np.isfinite(xy).all(axis=1)
    if not ok.any():   # no coordinates: a spring layout keeps the map usable
        import networkx as nx
        g = nx.Graph([tuple(map(int, e)) for e in net.link_nodes])
        pos = nx.spring_layout(g, seed=0)
        xy = np.array([pos.get(i, (np.nan, np.nan)) for i in range(net.n_nodes)])
    a, b = net.link_nodes[:, 0], net.link_nodes[:, 1]
    seg = np.stack([xy[a], xy[b]], axis=1)
    dashed = np.array([lid in lost for lid in net.link_ids])
    ax.add_collection(LineCollection(seg[~dashed], colors="#999999", linewidths=1.0, zorder=1))
    if dashed.any():
        ax.add_collection(LineCollection(seg[dashed], colors="red", linewidths=1.8,
                                         linestyles="--", zorder=2))
    ax.scatter(xy[:, 0], xy[:, 1], s=6, c="#666666", zorder=3)
    handles = []
    for z, zone in enumerate(sp.zones):
        col = _COLOURS[z % len(_COLOURS)]
        idx = [net.node_index(n) for n in zone["nodes"]]
        ax.scatter(xy[idx, 0], xy[idx, 1], s=90, facecolors="none", edgecolors=col,
                   linewidths=2, zorder=4)
        bi = net.node_index(zone["booster"])
        ax.scatter([xy[bi, 0]], [xy[bi, 1]], s=140, marker="^", c=col, edgecolors="black",
                   zorder=5)
        handles.append(Line2D([], [], marker="^", color=col, linestyle="",
                              label=f"booster {zone['booster']}: {', '.join(zone['nodes'])}"))
    for n in sp.uncontrolled:
        i = net.node_index(n)
        ax.scatter([xy[i, 0]], [xy[i, 1]], s=90, marker="x", c="black", zorder=5)
    if sp.uncontrolled:
        handles.append(Line2D([], [], marker="x", color="black", linestyle="",
                              label=f"uncontrolled: {', '.join(sp.uncontrolled)}"))
    if dashed.any():
        handles.append(Line2D([], [], color="red", linestyle="--",
                              label=f"faulted: {', '.join(sorted(lost))}"))
    if net.n_nodes <= 120:
        for i, nid in enumerate(net.node_ids):
            if np.isfinite(xy[i]).all():
                ax.annotate(nid, xy[i], fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_title(f"{net.path.name} — state {sp.name}"
                 + (f" (faults: {', '.join(sp.active_faults)})" if sp.active_faults else ""))
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xticks([])
    ax.set_yticks([])
    if handles:
        ax.legend(handles=handles, fontsize=7, loc="best")
    return fig


def write_maps(net: Network, states: list[StatePartition], faults_of, out_dir: Path) -> list[Path]:
    """``partition_<state>.png`` and ``.svg`` per state in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for sp in states:
        fig = _figure(net, sp, faults_of(sp))
        safe = "".join(c if c.isalnum() or c in "-_+" else "_" for c in sp.name)
        png = out_dir / f"partition_{safe}.png"
        svg = out_dir / f"partition_{safe}.svg"
        FigureCanvasAgg(fig).print_png(str(png))
        FigureCanvasSVG(fig).print_svg(str(svg))
        written += [png, svg]
    return written


__all__ = ["write_maps", "faulted_links"]
