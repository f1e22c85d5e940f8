"""A run's interactive figures (Plotly figure dicts, :mod:`.report_plotly`): chlorine at the
monitored nodes against the band, the booster values against their bounds, a zoom around each
fault window, the operational state and ω per zone, and the distributed cooperation.

Every function takes :class:`~dwqc_cli.results.report_data.RunData` and returns a figure dict
or None when the run has nothing to show. Time axes are clock time (x in ms from the start),
chlorine and SETPOINT / FLOWPACED booster values in mg/L, MASS boosters in mg/min.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dwqc_cli.results import report_plotly as P
from dwqc_cli.results.report_data import RunData
from dwqc_cli.results.story import natural_key, percent

ZOOM_BEFORE_H, ZOOM_AFTER_H = 1.0, 2.0      # hours shown before a fault and after its repair
ZOOM_OPEN_H = 4.0                           # hours shown after a fault that never ends


def _after_fill(y: np.ndarray, low: float) -> np.ndarray:
    """Mask of the values from the first one at or above ``low`` on (all when the signal
    never gets there): the start-up fill from 0 mg/L is left out of the axis range."""
    reached = np.flatnonzero(np.asarray(y, dtype=float) >= low)
    mask = np.ones(len(y), dtype=bool)
    if reached.size:
        mask[:reached[0]] = False
    return mask


def chlorine_range(run: RunData, nodes, t_mask: np.ndarray | None = None) -> list[float]:
    """A y range holding the bands with half a band-width around them and every value after
    the start-up fill (mg/L)."""
    lo = min(run.band[n][0] for n in nodes)
    hi = max(run.band[n][1] for n in nodes)
    seen = []
    for n in nodes:
        y = run.chlorine.column(n)
        keep = _after_fill(y, run.band[n][0])
        if t_mask is not None:
            keep &= t_mask
        seen.append(y[keep])
    y = np.concatenate(seen) if seen else np.array([])
    y = y[np.isfinite(y)]
    span = hi - lo
    ymin = min(lo - 0.5 * span, float(y.min()) if y.size else lo)
    ymax = max(hi + 0.5 * span, float(y.max()) if y.size else hi)
    pad = 0.04 * (ymax - ymin)
    return [ymin - pad, ymax + pad]


def _band_shapes(run: RunData, nodes, yref: str = "y", legend: bool = True) -> list[dict]:
    """The band shaded and the tightened band dashed, where every node has the same band."""
    bands = {run.band[n] for n in nodes}
    if len(bands) != 1:
        return []
    lo, hi = next(iter(bands))
    out = [P.band_rect(lo, hi, yref, legend)]
    sz = run.safety_zone
    if sz > 0:
        out += [P.hline(lo + sz, P.BAND, "dash", "tightened band" if legend else None,
                        yref=yref, group="tightened band"),
                P.hline(hi - sz, P.BAND, "dash", None, yref=yref, group="tightened band")]
    return out


def _node_traces(run: RunData, nodes, sl: slice, yaxis: str = "y", legend: bool = True,
                 extras: bool = True) -> list[dict]:
    """Per node: the chlorine (its legend entry toggles the node), where they differ the
    measured value (dotted), its band where bands differ, and the uncontrolled run (grey,
    shown from the legend)."""
    t = run.chlorine.t_h[sl]
    x = P.ms(t)
    uniform = len({run.band[n] for n in nodes}) == 1
    share = run.kpis.get("in_band_fraction") or {}
    base = run.baseline
    out: list[dict] = []
    base_traces: list[dict] = []
    for k, n in enumerate(nodes):
        c, group = P.color(k), f"node {n}"
        y = run.chlorine.column(n)[sl]
        out.append({"type": "scatter", "mode": "lines", "x": x, "y": P.values(y),
                    "name": P.esc(f"node {n} ({percent(share.get(n))})" if n in share
                                  else f"node {n}"),
                    "legendgroup": P.esc(group), "showlegend": legend, "yaxis": yaxis,
                    "line": {"color": c, "width": 1.6},
                    "hovertemplate": "%{y:.3f} mg/L"})
        if not extras:
            continue
        if run.measured is not None and n in run.measured.ids:
            ym = run.measured.column(n)[sl]
            if np.nanmax(np.abs(ym - y), initial=0.0) > 1e-9:
                out.append({"type": "scatter", "mode": "lines", "x": x, "y": P.values(ym),
                            "name": P.esc(f"node {n} measured"), "legendgroup": P.esc(group),
                            "showlegend": False, "yaxis": yaxis,
                            "line": {"color": c, "width": 1.2, "dash": "dot"},
                            "hovertemplate": "measured %{y:.3f} mg/L"})
        if not uniform:
            lo, hi = run.band[n]
            out.append({"type": "scatter", "mode": "lines", "x": [x[0], x[-1], None, x[0], x[-1]],
                        "y": [lo, lo, None, hi, hi], "name": P.esc(f"node {n} band"),
                        "legendgroup": P.esc(group), "showlegend": False, "yaxis": yaxis,
                        "line": {"color": c, "width": 1, "dash": "dash"}, "hoverinfo": "skip"})
        if base is not None and n in base.chlorine.ids:
            bt = base.chlorine.t_h
            keep = (bt >= t[0] - 1e-9) & (bt <= t[-1] + 1e-9)
            base_traces.append({
                "type": "scatter", "mode": "lines", "x": P.ms(bt[keep]),
                "y": P.values(base.chlorine.column(n)[keep]),
                "name": "without control (every node; click to show)",
                "legendgroup": "uncontrolled", "showlegend": legend and not base_traces,
                "visible": "legendonly", "yaxis": yaxis,
                "line": {"color": c, "width": 1, "dash": "longdash"}, "opacity": 0.7,
                "hovertemplate": P.esc(f"node {n}") + " uncontrolled %{y:.3f} mg/L<extra></extra>"})
    return out + base_traces


def _window_shapes(run: RunData) -> list[dict]:
    window = run.kpis.get("evaluation_window_h") or [0.0, run.duration_h]
    return [{"type": "line", "xref": "x", "yref": "paper", "x0": w * P.MS_PER_H,
             "x1": w * P.MS_PER_H, "y0": 0, "y1": 1, "name": "evaluation window",
             "showlegend": k == 0, "legendgroup": "window",
             "line": {"color": "#495057", "width": 1, "dash": "dot"}}
            for k, w in enumerate(window)]


def chlorine_figure(run: RunData) -> dict | None:
    """Chlorine at every monitored node over the run (one line each; click a legend entry to
    hide or show a node, double-click to show it alone) against the band (shaded) and the
    tightened band (dashed); measured values where a sensor fault makes them differ (dotted),
    the uncontrolled run (long dashes, from the legend), fault windows red, the evaluation
    window dotted. The y range leaves out the start-up fill from 0 mg/L (zoom out to see it)."""
    nodes = list(run.monitored)
    if not nodes:
        return None
    t_end = run.duration_h
    shapes = _band_shapes(run, nodes) + _window_shapes(run)
    fshapes, notes = P.fault_shapes(run.faults, t_end)
    dshapes, dnotes = P.day_marks(0.0, t_end)
    lay = P.layout(540, "chlorine (mg/L)", xaxis=P.time_axis(0.0, t_end),
                   shapes=fshapes + dshapes + shapes, annotations=notes + dnotes)
    lay["yaxis"]["range"] = chlorine_range(run, nodes)
    return {"data": _node_traces(run, nodes, slice(None)), "layout": lay}


def _booster_unit(run: RunData) -> str:
    kinds = {run.bounds.get(b, (0, 0, "SETPOINT"))[2] for b in run.boosters}
    if kinds == {"MASS"}:
        return "booster injection (mg/min)"
    if "MASS" in kinds:
        return "booster value (mg/L; MASS boosters mg/min)"
    what = {"SETPOINT": "booster set-point", "FLOWPACED": "booster dose"}
    return f"{what.get(next(iter(kinds)), 'booster value') if len(kinds) == 1 else 'booster value'} (mg/L)"


def _booster_traces(run: RunData, sl: slice, yaxis: str = "y", legend: bool = True) -> list[dict]:
    inj = run.injection
    x = P.ms(inj.t_h[sl])
    kg = run.kpis.get("chlorine_injected_kg_per_booster") or {}
    zoneless = set(run.zoneless_boosters)
    out = []
    for k, b in enumerate(inj.ids):
        kind = run.bounds.get(b, (0, 0, "SETPOINT"))[2]
        name = f"booster {b}" + (f" ({kg[b]:.2f} kg)" if b in kg else "")
        if b in zoneless:
            name += ", controls no monitored node"
        out.append({"type": "scatter", "mode": "lines", "x": x,
                    "y": P.values(inj.values[sl, k]), "name": P.esc(name),
                    "legendgroup": P.esc(f"booster {b}"), "showlegend": legend, "yaxis": yaxis,
                    "line": {"color": P.color(k + 13), "width": 1.5, "shape": "hv",
                             "dash": "dot" if b in zoneless else "solid"},
                    "hovertemplate": "%{y:.3f} " + ("mg/min" if kind == "MASS" else "mg/L")})
    return out


def _bound_shapes(run: RunData, yref: str = "y", legend: bool = True) -> list[dict]:
    bounds = {run.bounds[b][:2] for b in run.boosters if b in run.bounds}
    if len(bounds) != 1:
        return []
    lo, hi = next(iter(bounds))
    return [P.hline(lo, "#6c757d", "dash", "bounds u_min, u_max" if legend else None, yref=yref,
                    group="bounds"),
            P.hline(hi, "#6c757d", "dash", None, yref=yref, group="bounds")]


def booster_figure(run: RunData) -> dict | None:
    """Each booster's value over the run (held over each control step) against its bounds
    (dashed, when the boosters share them); the legend gives the chlorine each injected."""
    if not run.boosters:
        return None
    t_end = run.duration_h
    fshapes, notes = P.fault_shapes(run.faults, t_end)
    dshapes, dnotes = P.day_marks(0.0, t_end)
    return {"data": _booster_traces(run, slice(None)),
            "layout": P.layout(340, _booster_unit(run), xaxis=P.time_axis(0.0, t_end),
                               shapes=fshapes + dshapes + _bound_shapes(run),
                               annotations=notes + dnotes)}


def _omega_traces(run: RunData, t0: float, t1: float, yaxis: str = "y",
                  legend: bool = True) -> list[dict]:
    df = run.states
    out = []
    for k, z in enumerate(sorted(dict.fromkeys(df["zone"]), key=natural_key)):
        d = df[df["zone"] == z]
        t = d["time_s"].to_numpy(float) / 3600.0
        keep = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
        out.append({"type": "scatter", "mode": "lines", "x": P.ms(t[keep]),
                    "y": P.values(d["omega"].to_numpy(float)[keep], 3),
                    "name": P.esc(f"ω zone {z}"), "legendgroup": P.esc(f"zone {z}"),
                    "showlegend": legend, "yaxis": yaxis,
                    "line": {"color": P.color(k + 6), "width": 1.6, "shape": "hv"},
                    "hovertemplate": "ω %{y:.2f}"})
    return out


def _state_bars(run: RunData) -> list[dict]:
    """Per state one horizontal bar trace: a bar per zone and span of that state."""
    df = run.states
    t_end = max(run.duration_h, float(df["time_s"].max()) / 3600.0)
    spans: dict[str, dict[str, list]] = {}
    for z in sorted(dict.fromkeys(df["zone"]), key=natural_key):
        d = df[df["zone"] == z]
        t = np.append(d["time_s"].to_numpy(float) / 3600.0, t_end)
        st = d["state"].to_numpy()
        start = 0
        for i in range(1, len(st) + 1):
            if i == len(st) or st[i] != st[start]:
                s = spans.setdefault(str(st[start]), {"base": [], "x": [], "y": []})
                s["base"].append(t[start] * P.MS_PER_H)
                s["x"].append((t[i] - t[start]) * P.MS_PER_H)
                s["y"].append(P.esc(f"zone {z}"))
                start = i
    out = []
    for k, (state, s) in enumerate(spans.items()):
        out.append({"type": "bar", "orientation": "h", "base": s["base"], "x": s["x"],
                    "y": s["y"], "name": P.esc(state), "yaxis": "y",
                    "marker": {"color": P.STATE_COLORS.get(state.lower(), P.color(k + 2))},
                    "hovertemplate": P.esc(state) + "<extra>%{y}</extra>"})
    return out


def state_figure(run: RunData) -> dict | None:
    """Per zone: the operational state as coloured spans (top) and ω, the switching weight
    of the new controller (0..1), as a line (bottom)."""
    df = run.states
    if df is None or df.empty:
        return None
    t_end = max(run.duration_h, float(df["time_s"].max()) / 3600.0)
    zones = len(set(df["zone"]))
    fshapes, notes = P.fault_shapes(run.faults, t_end, legend=False)
    lay = P.layout(220 + 36 * zones, "", xaxis=P.time_axis(0.0, t_end), barmode="overlay",
                   shapes=fshapes, annotations=notes, hovermode="closest")
    lay["yaxis"] = {"domain": [0.5, 1.0], "title": {"text": "operational state per zone"},
                    "automargin": True, "autorange": "reversed"}
    lay["yaxis2"] = {"domain": [0.0, 0.4], "range": [-0.08, 1.08], "title": {"text": "ω (0..1)"},
                     "gridcolor": "#edf0f2", "automargin": True}
    lay["xaxis"]["anchor"] = "y2"
    return {"data": _state_bars(run) + _omega_traces(run, 0.0, t_end, "y2"), "layout": lay}


def zoom_window(run: RunData, fault: Any) -> tuple[float, float]:
    """Hours shown around ``fault``: from 1 h before it to 2 h after its repair (4 h after
    its start when it lasts to the end), inside the run."""
    stop = fault.end_h if fault.end_h is not None else fault.start_h + ZOOM_OPEN_H
    return max(0.0, fault.start_h - ZOOM_BEFORE_H), min(run.duration_h, stop + ZOOM_AFTER_H)


def _switch_shapes(run: RunData, t0: float, t1: float) -> list[dict]:
    """Switching events (a zone's new controller starts, or runs alone) as vertical lines."""
    out = []
    for e in run.kpis.get("switching_events") or []:
        h = e.get("time_h", (e.get("time_s") or 0) / 3600.0)
        if not isinstance(h, (int, float)) or not t0 <= h <= t1:
            continue
        eng = e.get("event") == "engaged"
        out.append({"type": "line", "xref": "x", "yref": "paper", "x0": h * P.MS_PER_H,
                    "x1": h * P.MS_PER_H, "y0": 0, "y1": 1,
                    "name": "new controller alone" if eng else "switch starts",
                    "legendgroup": "engaged" if eng else "switch",
                    "line": {"color": "#1d3557" if eng else "#457b9d", "width": 1,
                             "dash": "solid" if eng else "dash"}})
    seen = set()
    for s in out:
        s["showlegend"] = s["legendgroup"] not in seen
        seen.add(s["legendgroup"])
    return out


def fault_zoom(run: RunData, fault: Any) -> dict | None:
    """The hours around one fault, readable however long the run: chlorine at the monitored
    nodes against the band (top), the booster values (middle) and, with operational states,
    ω per zone (bottom: a ramp over a few steps is soft switching, a jump hard switching);
    the fault window red, switching events as vertical lines."""
    nodes = list(run.monitored)
    if not nodes:
        return None
    t0, t1 = zoom_window(run, fault)
    t = run.chlorine.t_h
    idx = np.flatnonzero((t >= t0 - 1e-9) & (t <= t1 + 1e-9))
    if idx.size < 2:
        return None
    sl = slice(int(idx[0]), int(idx[-1]) + 1)
    has_states = run.states is not None and not run.states.empty
    rows = (["y", "y2", "y3"] if has_states else ["y", "y2"]) if run.boosters else ["y"]
    domains = {1: [[0, 1]], 2: [[0.42, 1], [0, 0.34]], 3: [[0.52, 1], [0.24, 0.46], [0, 0.18]]}
    data = _node_traces(run, nodes, sl, extras=True)
    fshapes, notes = P.fault_shapes([fault], run.duration_h, legend=True)
    shapes = fshapes + _band_shapes(run, nodes) + _switch_shapes(run, t0, t1)
    lay = P.layout(680 if len(rows) == 3 else 520, "", xaxis=P.time_axis(t0, t1),
                   shapes=shapes, annotations=notes)
    lay["yaxis"] = {**lay["yaxis"], "title": {"text": "chlorine (mg/L)"},
                    "domain": domains[len(rows)][0],
                    "range": chlorine_range(run, nodes, (t >= t0) & (t <= t1))}
    if len(rows) > 1:
        data += _booster_traces(run, sl, "y2")
        lay["yaxis2"] = {"domain": domains[len(rows)][1], "title": {"text": _booster_unit(run)},
                         "gridcolor": "#edf0f2", "automargin": True}
    if len(rows) > 2:
        data += _omega_traces(run, t0, t1, "y3")
        lay["yaxis3"] = {"domain": domains[3][2], "range": [-0.08, 1.08],
                         "title": {"text": "ω (0..1)"}, "gridcolor": "#edf0f2",
                         "automargin": True}
    lay["xaxis"]["anchor"] = rows[-1]
    return {"data": data, "layout": lay}


def cooperation_figure(run: RunData) -> dict | None:
    """Distributed runs: cooperative sweeps per control step and, where the run compared
    each step with the centralised QP, how far (%) the agreed plan's cost lies above the
    centralised optimum (log scale, the 1 % line dashed)."""
    df = run.cooperation
    if df is None or df.empty:
        return None
    t = df["time_s"].to_numpy(float) / 3600.0
    t_end = max(float(t[-1]) if t.size else 0.0, run.duration_h)
    data = [{"type": "scatter", "mode": "lines", "x": P.ms(t),
             "y": P.values(df["iterations"].to_numpy(float), 2), "name": "sweeps per step",
             "line": {"color": "#1d3557", "width": 1.4, "shape": "hv"},
             "hovertemplate": "%{y} sweep(s)"}]
    lay = P.layout(300, "sweeps per step (count)", xaxis=P.time_axis(0.0, t_end))
    if {"cost", "cost_centralized"} <= set(df.columns):
        c, cc = df["cost"].to_numpy(float), df["cost_centralized"].to_numpy(float)
        ok = np.isfinite(c) & np.isfinite(cc) & (cc > 0)
        if ok.any():
            gap = np.maximum(100.0 * (c[ok] / cc[ok] - 1.0), 1e-4)
            within = float(np.mean(gap <= 1.0))
            data.append({"type": "scatter", "mode": "lines+markers", "x": P.ms(t[ok]),
                         "y": P.values(gap, 5), "yaxis": "y2",
                         "name": f"cost above centralised (within 1 % at {percent(within)} "
                                 "of steps)",
                         "line": {"color": "#e76f51", "width": 1}, "marker": {"size": 3},
                         "hovertemplate": "%{y:.3g} % above centralised"})
            lay.update(height=460, shapes=[P.hline(1.0, "#6c757d", "dash", "1 %", yref="y2")])
            lay["yaxis"]["domain"] = [0.58, 1.0]
            lay["yaxis2"] = {"domain": [0.0, 0.45], "type": "log", "automargin": True,
                             "title": {"text": "above centralised (%)"}, "gridcolor": "#edf0f2"}
            lay["xaxis"]["anchor"] = "y2"
    return {"data": data, "layout": lay}
