"""Comparison figures of several runs (Plotly figure dicts, :mod:`.report_plotly`): in-band
share per monitored node, chlorine per node (a menu picks the node), the difference of each
run's chlorine from the first run's, and ω per zone. Time axes clock time, chlorine mg/L."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dwqc_cli.results import report_plotly as P
from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.report_plots import chlorine_range
from dwqc_cli.results.story import natural_key


def common_nodes(runs: Sequence[RunData]) -> list[str]:
    return [n for n in runs[0].monitored if all(n in r.monitored for r in runs[1:])]


def compare_in_band(runs: Sequence[RunData], labels: Sequence[str]) -> dict | None:
    """Dot plot: in-band share (%) per monitored node (rows, natural order), one marker per
    run; the axis starts just below the lowest share, so 97 % and 100 % are told apart."""
    nodes = list(dict.fromkeys(n for r in runs for n in (r.kpis.get("in_band_fraction") or {})))
    if not nodes:
        return None
    nodes = sorted(nodes, key=natural_key)
    data, lowest = [], 100.0
    for k, (r, lab) in enumerate(zip(runs, labels)):
        share = r.kpis.get("in_band_fraction") or {}
        v = [100.0 * share[n] if n in share else None for n in nodes]
        lowest = min([lowest] + [x for x in v if x is not None])
        data.append({"type": "scatter", "mode": "markers", "x": v,
                     "y": [P.esc(f"node {n}") for n in nodes], "name": P.esc(lab),
                     "marker": {"size": 10, "color": P.color(k), "opacity": 0.85,
                                "line": {"color": "#fff", "width": 1}},
                     "hovertemplate": "%{x:.1f} % in band"})
    left = max(0.0, min(95.0, np.floor((lowest - 1.0) / 5.0) * 5.0))
    lay = P.layout(max(260, 26 * len(nodes) + 90), "", hovermode="closest",
                   xaxis={"range": [left, 100.8], "title": {"text": "share of the evaluation "
                          "window in band (%; dashed: 99 %)"}, "gridcolor": "#edf0f2",
                          "ticksuffix": " %"},
                   shapes=[{"type": "line", "xref": "x", "yref": "paper", "x0": 99, "x1": 99,
                            "y0": 0, "y1": 1, "line": {"color": "#2b9348", "dash": "dash"}}])
    lay["yaxis"] = {"autorange": "reversed", "automargin": True, "type": "category",
                    "title": {"text": "monitored node (.inp id)"}}
    return {"data": data, "layout": lay}


def _node_menu(nodes: Sequence[str], per_node: int, extra: int = 0) -> list[dict]:
    """A dropdown showing one node's ``per_node`` traces at a time (``extra`` traces after
    them always shown)."""
    buttons = []
    for j, n in enumerate(nodes):
        vis = [i // per_node == j for i in range(per_node * len(nodes))] + [True] * extra
        buttons.append({"label": P.esc(f"node {n}"), "method": "restyle",
                        "args": [{"visible": vis}]})
    return [{"type": "dropdown", "buttons": buttons, "x": 0, "xanchor": "left", "y": 1.02,
             "yanchor": "bottom", "showactive": True, "bgcolor": "#f1f3f5"}]


def compare_chlorine(runs: Sequence[RunData], labels: Sequence[str]) -> dict | None:
    """Chlorine at one monitored node (menu: which), every run over the band."""
    nodes = common_nodes(runs)
    if not nodes:
        return None
    t_end = max(r.duration_h for r in runs)
    data = []
    for j, n in enumerate(nodes):
        for k, (r, lab) in enumerate(zip(runs, labels)):
            data.append({"type": "scatter", "mode": "lines", "x": P.ms(r.chlorine.t_h),
                         "y": P.values(r.chlorine.column(n)), "name": P.esc(lab),
                         "legendgroup": f"run{k}", "showlegend": True, "visible": j == 0,
                         "line": {"color": P.color(k), "width": 1.4},
                         "hovertemplate": "%{y:.3f} mg/L"})
    lo, hi = runs[0].band[nodes[0]]
    lay = P.layout(420, "chlorine (mg/L)", xaxis=P.time_axis(0.0, t_end),
                   updatemenus=_node_menu(nodes, len(runs)),
                   shapes=[P.band_rect(lo, hi)] + P.day_marks(0.0, t_end)[0])
    lay["yaxis"]["range"] = chlorine_range(runs[0], nodes)
    lay["margin"]["t"] = 60
    return {"data": data, "layout": lay}


def _on_grid(t_ref: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` at times ``t`` read at ``t_ref`` (NaN outside ``t``)."""
    if t.shape == t_ref.shape and np.allclose(t, t_ref):
        return y
    return np.interp(t_ref, t, y, left=np.nan, right=np.nan)


def compare_difference(runs: Sequence[RunData], labels: Sequence[str]) -> dict | None:
    """Each run's chlorine minus the first run's at every common monitored node (mg/L; one
    line per node and run, legend entries toggle them): where and when two runs differ, e.g.
    soft against hard switching only around the switches."""
    nodes = common_nodes(runs)
    if len(runs) < 2 or not nodes:
        return None
    ref = runs[0]
    t = ref.chlorine.t_h
    x = P.ms(t)
    data = []
    for k, (r, lab) in enumerate(zip(runs[1:], labels[1:]), start=1):
        for j, n in enumerate(nodes):
            d = _on_grid(t, r.chlorine.t_h, r.chlorine.column(n)) - ref.chlorine.column(n)
            data.append({"type": "scatter", "mode": "lines", "x": x, "y": P.values(d),
                         "name": P.esc(f"node {n}"), "legendgroup": P.esc(lab),
                         "legendgrouptitle": {"text": P.esc(f"{lab} − {labels[0]}")},
                         "line": {"color": P.color(j), "width": 1.3,
                                  "dash": ["solid", "dash", "dot", "dashdot"][(k - 1) % 4]},
                         "hovertemplate": "%{y:+.3f} mg/L"})
    t_end = ref.duration_h
    fshapes, notes = P.fault_shapes(ref.faults, t_end)
    zero = P.hline(0.0, "#495057", "solid", None, 1.0)
    lay = P.layout(400, f"chlorine minus {P.esc(labels[0])}'s (mg/L)",
                   xaxis=P.time_axis(0.0, t_end), shapes=fshapes + [zero] + P.day_marks(0, t_end)[0],
                   annotations=notes, legend={"font": {"size": 11}, "groupclick": "toggleitem"})
    return {"data": data, "layout": lay}


def compare_omega(runs: Sequence[RunData], labels: Sequence[str]) -> dict | None:
    """ω per zone for every run that has operational states (soft switching ramps, hard
    switching jumps); a menu picks the zone."""
    have = [(r, lab, k) for k, (r, lab) in enumerate(zip(runs, labels))
            if r.states is not None and not r.states.empty]
    if len(have) < 2:
        return None
    zones = sorted(dict.fromkeys(z for r, _, _ in have for z in r.states["zone"]), key=natural_key)
    t_end = max(r.duration_h for r, _, _ in have)
    data = []
    for j, z in enumerate(zones):
        for r, lab, k in have:
            d = r.states[r.states["zone"] == z]
            data.append({"type": "scatter", "mode": "lines",
                         "x": P.ms(d["time_s"].to_numpy(float) / 3600.0),
                         "y": P.values(d["omega"].to_numpy(float), 3), "name": P.esc(lab),
                         "legendgroup": f"run{k}", "visible": j == 0,
                         "line": {"color": P.color(k), "width": 1.5, "shape": "hv"},
                         "hovertemplate": "ω %{y:.2f}"})
    menu = _node_menu(zones, len(have))
    for b, z in zip(menu[0]["buttons"], zones):
        b["label"] = P.esc(f"zone {z}")
    lay = P.layout(320, "ω (0..1)", xaxis=P.time_axis(0.0, t_end), updatemenus=menu)
    lay["yaxis"]["range"] = [-0.08, 1.08]
    lay["margin"]["t"] = 60
    return {"data": data, "layout": lay}
