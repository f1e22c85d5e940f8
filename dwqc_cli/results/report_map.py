"""The report's network map as a Plotly figure: monitored nodes filled by their in-band share
(one legend entry per share class), ringed in their zone's colour; boosters, critical pipes,
faulted links, reservoirs and tanks marked, each kind a legend entry (click to hide), every
node named on hover.

Positions are the .inp coordinates (a spring layout where they are missing), drawn with one
aspect ratio. Links are one trace per kind (segments separated by gaps), so a network of
thousands of links stays small.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.results import report_plotly as P
from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.story import natural_key, percent

SHARE_CLASSES = [(0.9, "#c1121f", "< 90 %"), (0.99, "#f4a261", "90–99 %"),
                 (float("inf"), "#2b9348", "≥ 99 %")]
NO_SHARE = "#dee2e6"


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


def _segments(xy: np.ndarray, ends: np.ndarray) -> tuple[list, list]:
    """x and y of line segments (``ends``: k x 2 node indices) with a gap after each."""
    if not len(ends):
        return [], []
    p = xy[ends]                                           # k x 2 x 2
    gap = np.full((len(ends), 1), np.nan)
    x = np.hstack([p[:, :, 0], gap]).ravel()
    y = np.hstack([p[:, :, 1], gap]).ravel()
    return P.values(x, 2), P.values(y, 2)


def _midpoints(xy: np.ndarray, ends: np.ndarray) -> np.ndarray:
    return xy[ends].mean(axis=1) if len(ends) else np.zeros((0, 2))


def map_links(run: RunData, xy: np.ndarray) -> list[dict]:
    """Pipes, pumps and valves; critical pipes orange, faulted links dashed red (with their
    names on hover at the link's middle)."""
    net = run.network
    ok = np.isfinite(xy[net.link_nodes]).all(axis=(1, 2))
    faulted = {f.link: f for f in run.faulted_links}
    fmask = np.array([lid in faulted for lid in net.link_ids], dtype=bool) & ok
    critical = {str(c.get("link")) for c in run.critical_pipes}
    cmask = np.array([lid in critical for lid in net.link_ids], dtype=bool) & ~fmask & ok
    kinds = np.array(net.link_types)
    big = net.n_nodes > 500
    out = []
    for kind, col, lw in (("pipe", "#8d99ae", 0.8 if big else 1.6), ("pump", "#6a4c93", 3.0),
                          ("valve", "#e76f51", 3.0)):
        m = ok & (kinds == kind) & ~fmask & ~cmask
        if m.any():
            x, y = _segments(xy, net.link_nodes[m])
            out.append({"type": "scatter", "mode": "lines", "x": x, "y": y, "name": kind + "s",
                        "line": {"color": col, "width": lw}, "hoverinfo": "skip"})
    for mask, name, col, lw, dash, label in (
            (cmask, "critical pipe (its loss cuts a booster off)", "#f4a261", 5.0, "solid",
             lambda lid: f"critical pipe {lid}"),
            (fmask, "faulted link", "#d62828", 4.0, "dash",
             lambda lid: f"link {lid}: fault {faulted[lid].id}")):
        if not mask.any():
            continue
        x, y = _segments(xy, net.link_nodes[mask])
        out.append({"type": "scatter", "mode": "lines", "x": x, "y": y, "name": name,
                    "legendgroup": name, "line": {"color": col, "width": lw, "dash": dash},
                    "hoverinfo": "skip"})
        mid = _midpoints(xy, net.link_nodes[mask])
        ids = [net.link_ids[j] for j in np.flatnonzero(mask)]
        out.append({"type": "scatter", "mode": "markers+text", "x": P.values(mid[:, 0], 2),
                    "y": P.values(mid[:, 1], 2), "legendgroup": name, "showlegend": False,
                    "text": [P.esc(lid if mask is cmask else faulted[lid].id) for lid in ids],
                    "textposition": "top right", "textfont": {"color": col, "size": 11},
                    "marker": {"size": 10, "color": col, "opacity": 0.01},
                    "hovertext": [P.esc(label(lid)) for lid in ids], "hoverinfo": "text",
                    "name": name})
    return out


def zones_of(run: RunData) -> tuple[dict[str, str], dict[str, str]]:
    """Each zone's colour (by its booster, natural order) and the first zone of each node."""
    zone_color: dict[str, str] = {}
    zone_of_node: dict[str, str] = {}
    for k, (z, nodes) in enumerate(sorted((run.zones or {}).items(),
                                          key=lambda kv: natural_key(kv[0]))):
        if not nodes:
            continue
        zone_color[z] = P.color(k)
        for x in nodes:
            zone_of_node.setdefault(x, z)
    return zone_color, zone_of_node


def _points(xy, index, ids, name, symbol, size, fill, ring, ring_w, hover, group=None,
            show_text=True) -> dict:
    pts = np.array([xy[index[i]] for i in ids]) if ids else np.zeros((0, 2))
    return {"type": "scatter", "mode": "markers+text" if show_text else "markers",
            "x": P.values(pts[:, 0], 2), "y": P.values(pts[:, 1], 2), "name": name,
            "legendgroup": group or name, "text": [P.esc(i) for i in ids],
            "textposition": "bottom right", "textfont": {"size": 10, "color": "#343a40"},
            "marker": {"symbol": symbol, "size": size, "color": fill,
                       "line": {"color": ring, "width": ring_w}},
            "hovertext": [P.esc(h) for h in hover], "hoverinfo": "text"}


def map_nodes(run: RunData, xy: np.ndarray) -> list[dict]:
    """Junctions as small dots, reservoirs and tanks as squares, monitored nodes by in-band
    share class (ring: zone colour), boosters as triangles (zone colour; hollow: controls no
    monitored node), faulted boosters and sensors crossed. Long because it walks the marker
    kinds in drawing order, each a legend entry."""
    net = run.network
    index = {nid: i for i, nid in enumerate(net.node_ids)}
    fin = np.isfinite(xy).all(axis=1)
    out = [{"type": "scatter", "mode": "markers", "x": P.values(xy[fin, 0], 2),
            "y": P.values(xy[fin, 1], 2), "name": "junctions",
            "marker": {"size": 3 if net.n_nodes > 500 else 5, "color": "#adb5bd"},
            "hovertext": [P.esc(f"node {n}") for n, f in zip(net.node_ids, fin) if f],
            "hoverinfo": "text"}]
    src = [n for n, t in zip(net.node_ids, net.node_types) if t in ("reservoir", "tank")]
    if src:
        kinds = dict(zip(net.node_ids, net.node_types))
        out.append(_points(xy, index, src, "reservoir / tank", "square", 11, "#264653",
                           "#264653", 1, [f"{kinds[n]} {n}" for n in src], show_text=False))
    zone_color, zone_of_node = zones_of(run)
    share = run.kpis.get("in_band_fraction") or {}
    chl = run.kpis.get("chlorine_mg_L") or {}
    mon = [m for m in run.monitored if m in index]
    for lo_edge, (edge, fill, label) in zip([-1.0, 0.9, 0.99], SHARE_CLASSES):
        ids = [m for m in mon if share.get(m) is not None and lo_edge <= share[m] < edge]
        if not ids:
            continue
        hover = [f"monitored node {m}: {percent(share[m])} in band"
                 + (f", {chl[m]['min']:.3f}–{chl[m]['max']:.3f} mg/L" if m in chl else "")
                 + (f", zone of booster {zone_of_node[m]}" if m in zone_of_node else "")
                 for m in ids]
        out.append(_points(xy, index, ids, f"monitored, {label} in band", "circle", 15, fill,
                           [zone_color.get(zone_of_node.get(m, ""), "#1d3557") for m in ids],
                           3.5, hover))
    rest = [m for m in mon if share.get(m) is None]
    if rest:
        out.append(_points(xy, index, rest, "monitored", "circle", 15, NO_SHARE, "#1d3557", 3.5,
                           [f"monitored node {m}" for m in rest]))
    zoneless = set(run.zoneless_boosters)
    boo = [b for b in run.boosters if b in index]
    with_zone = [b for b in boo if b not in zoneless]
    if with_zone:
        out.append(_points(xy, index, with_zone, "booster (colour: its zone)" if zone_color
                           else "booster", "triangle-up", 17,
                           [zone_color.get(b, "#2a9d8f") for b in with_zone], "#1b4332", 1.5,
                           [f"booster {b}: controls "
                            + (", ".join((run.zones or {}).get(b, [])) or "–") for b in with_zone]))
    free = [b for b in boo if b in zoneless]
    if free:
        out.append(_points(xy, index, free, "booster controlling no monitored node (normal "
                           "state)", "triangle-up-open", 17, "#6c757d", "#6c757d", 2.4,
                           [f"booster {b}: controls no monitored node" for b in free]))
    bad: dict[str, list[str]] = {}
    for x in run.faults:
        if x.type in ("booster_failure", "sensor_fault") and x.node in index:
            bad.setdefault(x.node, []).append(x.id)
    if bad:
        ids = sorted(bad, key=natural_key)
        out.append(_points(xy, index, ids, "faulted booster / sensor", "x-thin-open", 16,
                           "#d62828", "#d62828", 3.5,
                           [f"node {n}: fault {', '.join(bad[n])}" for n in ids], show_text=False))
    for z, c in zone_color.items():      # zone colours in the legend
        out.append({"type": "scatter", "mode": "markers", "x": [None], "y": [None],
                    "name": P.esc(f"zone of booster {z}"), "legendgroup": "zones",
                    "marker": {"symbol": "square", "size": 11, "color": c}})
    return out


def network_map(run: RunData) -> dict | None:
    """The network with its monitored nodes coloured by their in-band share over the
    evaluation window (red < 90 % < amber < 99 % < green), each ringed in its zone's colour;
    boosters as triangles, critical pipes orange, faulted links dashed red, reservoirs and
    tanks as squares; zoom with the mouse, hover a node for its id and result."""
    net = run.network
    xy = _layout(run)
    if xy is None:
        return None
    data = map_links(run, xy) + map_nodes(run, xy)
    hidden = {"visible": False, "showgrid": False, "zeroline": False}
    lay = P.layout(620, "", hovermode="closest", dragmode="pan",
                   xaxis={**hidden, "constrain": "domain"},
                   title={"text": P.esc(f"{net.path.name}: {net.n_nodes} nodes, {net.n_links} "
                                        "links"), "font": {"size": 13}, "x": 0.01})
    lay["yaxis"] = {**hidden, "scaleanchor": "x", "scaleratio": 1}
    lay["margin"] = {"l": 10, "r": 10, "t": 40, "b": 10}
    return {"data": data, "layout": lay}
