"""The report's network map as SVG: monitored nodes filled by their in-band share (with a
colour scale), ringed in their zone's colour; boosters, critical pipes, faulted links,
reservoirs and tanks marked, every marker kind in the legend.

Positions are the .inp coordinates (a spring layout where they are missing), scaled with one
aspect ratio into the map area; sizes are SVG pixels. Links are drawn as one ``<path>`` per
kind (pipe, pump, valve, critical, faulted), so a network of thousands of links stays small.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.results import svg
from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.report_plots import COLORS, PX
from dwqc_cli.results.story import natural_key

SHARE_CLASSES = [(0.9, "#c1121f", "< 90 %"), (0.99, "#f4a261", "90–99 %"),
                 (float("inf"), "#2b9348", "≥ 99 %")]
NO_SHARE = "#dee2e6"
WIDTH, HEIGHT = 11 * PX, 7 * PX
BOX = (0.01 * WIDTH, 0.06 * HEIGHT, 0.69 * WIDTH, 0.92 * HEIGHT)   # left, top, width, height


def share_color(share: float | None) -> str:
    """Fill of a monitored node with in-band share ``share`` (0..1): red below 90 %, amber
    below 99 %, green from 99 % (grey without a share)."""
    if share is None or not np.isfinite(share):
        return NO_SHARE
    return next(c for edge, c, _ in SHARE_CLASSES if share < edge)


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


def to_pixels(xy: np.ndarray, box: tuple[float, float, float, float] = BOX) -> np.ndarray:
    """Network coordinates -> pixels in ``box``: one scale for x and y (y up on the page),
    centred, with a small margin."""
    ok = np.isfinite(xy).all(axis=1)
    lo = xy[ok].min(axis=0) if ok.any() else np.zeros(2)
    hi = xy[ok].max(axis=0) if ok.any() else np.ones(2)
    span = np.maximum(hi - lo, 1e-9)
    left, top, w, h = box
    scale = 0.96 * min(w / span[0], h / span[1])
    cx, cy = left + w / 2, top + h / 2
    mid = (lo + hi) / 2
    return np.column_stack([cx + (xy[:, 0] - mid[0]) * scale, cy - (xy[:, 1] - mid[1]) * scale])


def _segments(p: np.ndarray, mask: np.ndarray) -> str:
    """Path data of the masked links (``p``: n x 2 x 2 pixel ends)."""
    return "".join(map("M{:.1f} {:.1f}L{:.1f} {:.1f}".format, *p[mask].reshape(-1, 4).T.tolist()))


def _label(p: np.ndarray, s: str, color: str, size: float, weight: str | None = None) -> str:
    """A label just right of and above pixel ``p``."""
    return svg.text(float(p[0]) + 4, float(p[1]) - 4, s, size, color=color, weight=weight)


def map_links(run: RunData, px: np.ndarray, big: bool) -> tuple[list[str], list[svg.Key]]:
    """Pipes, pumps and valves; critical pipes orange, faulted links dashed red: the SVG and
    the legend keys."""
    net = run.network
    segs = px[net.link_nodes]
    ok = np.isfinite(segs).all(axis=(1, 2))
    faulted = {f.link: f for f in run.faulted_links}
    fmask = np.array([lid in faulted for lid in net.link_ids], dtype=bool)
    critical = {str(c.get("link")) for c in run.critical_pipes}
    cmask = np.array([lid in critical for lid in net.link_ids], dtype=bool) & ~fmask & ok
    kinds = np.array(net.link_types)
    out: list[str] = []
    keys: list[svg.Key] = []
    for kind, color, lw in (("pipe", "#8d99ae", 0.8 if big else 1.7), ("pump", "#6a4c93", 2.9),
                            ("valve", "#e76f51", 2.9)):
        m = ok & (kinds == kind) & ~fmask & ~cmask
        if m.any():
            out.append(f'<path class="links-{kind}" d="{_segments(segs, m)}" fill="none" '
                       f'stroke="{color}" stroke-width="{lw:g}" stroke-linecap="round"/>')
            keys.append(("line", color, {"width": lw + 0.5}, kind))
    if cmask.any():
        out.append(f'<path class="links-critical" d="{_segments(segs, cmask)}" fill="none" '
                   'stroke="#f4a261" stroke-width="5.3" stroke-linecap="round"/>')
        out += [_label(segs[j].mean(axis=0), f"pipe {net.link_ids[j]}", "#b35c00", 10.0)
                for j in np.flatnonzero(cmask)]
        keys.append(("line", "#f4a261", {"width": 5.3},
                     "critical pipe (its loss cuts a booster off)"))
    fm = fmask & ok
    if fm.any():
        out.append(f'<path class="links-faulted" d="{_segments(segs, fm)}" fill="none" '
                   'stroke="#d62828" stroke-width="4" stroke-dasharray="8 5"/>')
        out += [_label(segs[j].mean(axis=0), faulted[net.link_ids[j]].id, "#d62828", 10.7, "bold")
                for j in np.flatnonzero(fm)]
        keys.append(("line", "#d62828", {"width": 4, "dash": "6 4"}, "faulted link"))
    return out, keys


def _zones(run: RunData) -> tuple[dict[str, str], dict[str, str]]:
    """Each zone's colour (by its booster, natural order) and the first zone of each node."""
    zone_color: dict[str, str] = {}
    zone_of_node: dict[str, str] = {}
    for k, (z, nodes) in enumerate(sorted((run.zones or {}).items(),
                                          key=lambda kv: natural_key(kv[0]))):
        if not nodes:
            continue
        zone_color[z] = COLORS[k % len(COLORS)]
        for x in nodes:
            zone_of_node.setdefault(x, z)
    return zone_color, zone_of_node


def map_nodes(run: RunData, px: np.ndarray, big: bool) -> tuple[list[str], list[svg.Key]]:
    """Junctions as dots, reservoirs and tanks, monitored nodes (fill: in-band share, ring:
    zone), boosters (zone colour; hollow: controls no monitored node), faulted boosters and
    sensors, labels: the SVG and the legend keys. Long because it walks the marker kinds
    in drawing order, each with its legend key next to it."""
    net = run.network
    index = {nid: i for i, nid in enumerate(net.node_ids)}
    fin = np.isfinite(px).all(axis=1)
    dots = "".join(map("M{:.1f} {:.1f}h0".format, *px[fin].T.tolist()))
    out = [f'<path class="junctions" d="{dots}" stroke="#adb5bd" '
           f'stroke-width="{1.9 if big else 3.8:g}" stroke-linecap="round" fill="none"/>']
    keys: list[svg.Key] = []
    src = [i for i, t in enumerate(net.node_types) if t in ("reservoir", "tank")]
    if src:
        out += [svg.marker("s", *px[i], 5.6, "#264653", cls="source") for i in src]
        keys.append(("s", "#264653", {}, "reservoir / tank"))
    zone_color, zone_of_node = _zones(run)
    mon = [m for m in run.monitored if m in index]
    share = run.kpis.get("in_band_fraction") or {}
    for m in mon:
        ring = zone_color.get(zone_of_node.get(m, ""), "#1d3557")
        out.append(svg.marker("o", *px[index[m]], 9.0, "none", ring, 4.0, cls="ring"))
    for m in mon:
        out.append(svg.marker("o", *px[index[m]], 7.0, share_color(share.get(m)), "#ffffff", 1.3,
                              cls="monitored"))
    if mon:
        keys.append(("o", "#2b9348", {"edge": "#1d3557", "width": 2.5},
                     "monitored node (fill: in-band share, ring: zone)"))
    boo = [b for b in run.boosters if b in index]
    zoneless = set(run.zoneless_boosters)
    with_zone = [b for b in boo if b not in zoneless]
    for b in with_zone:
        out.append(svg.marker("^", *px[index[b]], 10.0, zone_color.get(b, "#2a9d8f"), "#1b4332",
                              1.6, cls="booster"))
    if with_zone:
        keys.append(("^", "#2a9d8f", {"edge": "#1b4332", "width": 1.6},
                     "booster (colour: its zone)" if zone_color else "booster"))
    free = [b for b in boo if b in zoneless]
    for b in free:
        out.append(svg.marker("^", *px[index[b]], 10.0, "#ffffff", "#6c757d", 2.4,
                              cls="booster-free"))
    if free:
        keys.append(("^", "#ffffff", {"edge": "#6c757d", "width": 2.4},
                     "booster controlling no monitored node\n(normal state)"))
    failed = {x.node for x in run.faults if x.type == "booster_failure"}
    sensors = {x.node for x in run.faults if x.type == "sensor_fault" and x.node}
    bad = sorted((index[b] for b in failed | sensors if b in index))
    out += [svg.marker("x", *px[i], 7.5, "#d62828", lw=3.3, cls="faulted") for i in bad]
    if bad:
        keys.append(("x", "#d62828", {}, "faulted booster / sensor"))
    keys += [("rect", c, {}, f"zone of booster {z}") for z, c in zone_color.items()]
    labelled = set(mon) | set(boo)
    if len(labelled) <= 80:
        out += [svg.text(float(px[index[x]][0]) + 8, float(px[index[x]][1]) + 15, x, 10.0,
                         cls="node-label") for x in sorted(labelled, key=natural_key)]
    return out, keys


def _colour_scale(x: float, y: float) -> str:
    """The in-band share classes as a stacked colour scale from pixel (x, y) down (green on
    top)."""
    out = [svg.text(x, y, "in band", 10.7)]
    for k, (_, color, label) in enumerate(reversed(SHARE_CLASSES)):
        top = y + 8 + 22 * k
        out.append(svg.rect(x, top, 14, 22, color, cls="scale"))
        out.append(svg.text(x + 20, top + 11, label, 10.7, middle=True))
    return f'<g class="colour-scale">{"".join(out)}</g>'


def network_map(run: RunData) -> bytes | None:
    """The network with its monitored nodes coloured by their in-band share over the
    evaluation window (red < 90 % < amber < 99 % < green, the colour scale beside the
    legend), each ringed in its zone's colour; boosters as triangles (zone colour; hollow
    grey: a booster that controls no monitored node), critical pipes (their loss cuts a
    booster off) orange, faulted links dashed red, reservoirs and tanks as squares. Every
    marker kind is in the legend."""
    net = run.network
    xy = _layout(run)
    if xy is None:
        return None
    big = net.n_nodes > 500
    px = to_pixels(xy)
    links, keys = map_links(run, px, big)
    nodes, node_keys = map_nodes(run, px, big)
    legend, y_end = svg.legend_column(keys + node_keys, 0.71 * WIDTH, 0.06 * HEIGHT + 8)
    parts = links + nodes + [legend]
    height = HEIGHT
    if run.monitored:
        y0 = max(y_end + 14, 0.62 * HEIGHT)
        parts.append(_colour_scale(0.72 * WIDTH, y0))
        height = max(HEIGHT, y0 + 8 + 3 * 22 + 12)
    parts.append(svg.text(BOX[0] + BOX[2] / 2, 0.06 * HEIGHT - 12,
                          f"{net.path.name}: {net.n_nodes} nodes, {net.n_links} links — monitored "
                          "nodes coloured by their in-band share", 13.3, "middle", cls="title"))
    return svg.document(WIDTH, height, parts, f"{run.label}: network map")
