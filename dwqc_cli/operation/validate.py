"""One control step's inputs from the readings of a measurements file, with what was wrong.

For step k at t_k (s since the advisor's start) each sensor (element, quantity) takes its
newest reading with t_prev < time <= t_k + ``TIME_TOL_S`` (t_prev: the step before). What is
wrong is named, never fatal:

* ``unreadable`` (a time, unit or value that cannot be read), ``unknown`` (an element or
  quantity the scenario does not have),
* ``duplicate`` (one (time, element, quantity) twice; different values: ``conflicting``, both
  dropped), ``out_of_order`` (a sensor's times going back in the file),
* ``future`` (after t_k), ``repeated`` (already used at an earlier step), ``late`` (for a step
  already computed), ``stale`` (the newest reading older than ``max_age_s``), ``missing``
  (a monitored node without a reading),
* ``implausible`` (chlorine below -0.05 mg/L or far above what any source can make,
  flows far beyond the predicted ones, set-points outside the booster's bounds),
  ``stuck`` (a chlorine sensor at one value for ``stuck_after_s`` or longer).

A rejected chlorine reading is NaN to the controller (its output-bias estimate holds: the
model's estimate for that node); a missing flow takes the predicted hydraulics of the state
the controller holds (a status reported closed: 0); a missing applied value takes the
set-point last emitted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from dwqc_cli.config.units import clock_hm

TIME_TOL_S = 1.0          # a reading stamped this much after t_k still counts for step k
STUCK_TOL = 1e-12         # mg/L: readings this close are "the same value"
NEGATIVE_TOL = 0.05       # mg/L: an analyser's noise around zero reads slightly negative;
#                           below -NEGATIVE_TOL a chlorine reading is implausible


@dataclass(frozen=True)
class Limits:
    """What a reading may be. chlorine_max_mg_L: far above every source; flow_max: the
    network's flow units, far above every predicted flow; u_lo/u_hi: booster bounds."""

    chlorine_max_mg_L: float
    flow_max: float
    u_lo: np.ndarray
    u_hi: np.ndarray
    max_age_s: float
    stuck_after_s: float


@dataclass
class StepInputs:
    """The controller's inputs for one step (plain lists; None = no value)."""

    chlorine: list            # monitored order, mg/L (None: rejected or missing)
    outlet: list              # booster order: chlorine at the booster node, mg/L
    injection: list           # booster order: what was applied over the last step (None: the
    #                           last emitted set-point)
    flow: list                # link order, the network's flow units (None: not measured)
    status: list              # link order, 1 open / 0 closed (None: not measured)
    level: dict = field(default_factory=dict)    # tank -> level (recorded, not used)


def _anomaly(out: dict, kind: str, element: str, detail: str = "") -> None:
    a = out.setdefault(kind, {"kind": kind, "n": 0, "elements": [], "detail": detail})
    a["n"] += 1
    if element not in a["elements"]:
        a["elements"].append(element)
    if detail and not a["detail"]:
        a["detail"] = detail


def _drop_duplicates(df: pd.DataFrame, out: dict) -> pd.DataFrame:
    key = ["time_s", "element", "quantity"]
    dup = df.duplicated(key, keep=False)
    if not dup.any():
        return df
    keep = []
    for _, g in df[dup].groupby(key, sort=False):
        vals = g["value"].to_numpy()
        el = f"{g['quantity'].iloc[0]} {g['element'].iloc[0]}"
        if np.all((vals == vals[0]) | (np.isnan(vals) & np.isnan(vals[0]))):
            _anomaly(out, "duplicate", el, "the same reading twice in the file (one kept)")
            keep.append(g.index[0])
        else:
            _anomaly(out, "conflicting", el, "one time, two values (both dropped)")
    return df[~dup | df.index.isin(keep)]


def _out_of_order(df: pd.DataFrame, out: dict) -> None:
    for (el, q), g in df.groupby(["element", "quantity"], sort=False):
        t = g["time_s"].to_numpy()
        if t.size > 1 and np.any(np.diff(t) < 0):
            _anomaly(out, "out_of_order", f"{q} {el}", "times go back in the file (sorted)")


class Sensors:
    """Which (element, quantity) a scenario reads and where each goes."""

    def __init__(self, scenario, network):
        self.monitored = {n: i for i, n in enumerate(scenario.monitored_ids)}
        self.boosters = {b: i for i, b in enumerate(scenario.booster_ids)}
        self.links = {l: i for i, l in enumerate(network.link_ids)}
        self.tanks = {n for n, t in zip(network.node_ids, network.node_types) if t == "tank"}
        self.n_links = network.n_links

    def known(self, element: str, quantity: str) -> bool:
        if quantity == "chlorine":
            return element in self.monitored or element in self.boosters
        if quantity in ("flow", "status"):
            return element in self.links
        if quantity == "level":
            return element in self.tanks
        if quantity == "injection":
            return element in self.boosters
        return False


def _plausible(q: str, el: str, v: float, sensors: Sensors, lim: Limits) -> str:
    """'' or why the value cannot be right."""
    if not np.isfinite(v):
        return ""
    if q == "chlorine":
        if v < -NEGATIVE_TOL:
            return f"negative chlorine {v:g} mg/L (below -{NEGATIVE_TOL:g})"
        if v > lim.chlorine_max_mg_L:
            return f"{v:g} mg/L, above anything the sources make ({lim.chlorine_max_mg_L:g})"
    elif q == "flow" and abs(v) > lim.flow_max:
        return f"flow {v:g}, beyond {lim.flow_max:g} (10 x the largest predicted flow)"
    elif q == "level" and v < 0:
        return f"negative tank level {v:g}"
    elif q == "injection":
        b = sensors.boosters[el]
        if v < lim.u_lo[b] - 1e-9 or v > lim.u_hi[b] + 1e-9:
            return f"applied {v:g} outside the booster's bounds [{lim.u_lo[b]:g}, {lim.u_hi[b]:g}]"
    return ""


def assess(df: pd.DataFrame, t_k: float, t_prev: float | None, tracker: dict,
           sensors: Sensors, lim: Limits) -> tuple[StepInputs, list[dict], dict]:
    """(inputs, anomalies, new tracker) of the step at ``t_k`` from the readings ``df``
    (:func:`dwqc_cli.operation.measurements.tidy` rows). ``tracker``: per sensor ``"q|el"`` the
    last reading used (``t``, ``v``), since when its value stands (``since``) and its last
    accepted time (``valid``); the new one is returned, the old left as it was. Long because
    each rule is one short branch of the same pass over the readings."""
    out: dict[str, dict] = {}
    tracker = {k: dict(v) for k, v in tracker.items()}
    lo = -np.inf if t_prev is None else t_prev
    bad = df[~df["ok"]]
    for r in bad.itertuples(index=False):
        _anomaly(out, "unreadable", f"{r.quantity} {r.element}".strip(), r.why)
    good = df[df["ok"]]
    unknown = np.array([not sensors.known(e, q) for e, q in zip(good["element"],
                                                                good["quantity"])], dtype=bool)
    for r in good[unknown].itertuples(index=False):
        _anomaly(out, "unknown", f"{r.quantity} {r.element}",
                 "not a monitored node, booster, link or tank of the scenario")
    good = good[~unknown]
    _out_of_order(good, out)
    good = _drop_duplicates(good, out).sort_values("time_s", kind="stable")
    chosen: dict[tuple[str, str], tuple[float, float]] = {}
    for r in good.itertuples(index=False):
        key = f"{r.quantity}|{r.element}"
        seen = tracker.get(key, {}).get("t", -np.inf)
        if r.time_s > t_k + TIME_TOL_S:
            _anomaly(out, "future", f"{r.quantity} {r.element}",
                     f"stamped after {clock_hm(t_k)} (kept for a later step)")
        elif r.time_s <= seen:
            _anomaly(out, "repeated", f"{r.quantity} {r.element}",
                     "delivered again (already used at an earlier step)")
        elif r.time_s <= lo:
            _anomaly(out, "late", f"{r.quantity} {r.element}",
                     "arrived after its step was computed (not used)")
            tracker.setdefault(key, {})["t"] = float(r.time_s)
        else:
            chosen[(r.element, r.quantity)] = (float(r.time_s), float(r.value))
    nm, nb = len(sensors.monitored), len(sensors.boosters)
    inp = StepInputs(chlorine=[None] * nm, outlet=[None] * nb, injection=[None] * nb,
                     flow=[None] * sensors.n_links, status=[None] * sensors.n_links)
    for (el, q), (t, v) in chosen.items():
        key = f"{q}|{el}"
        tr = tracker.setdefault(key, {})
        prev_v, since = tr.get("v"), tr.get("since", t)
        same = prev_v is not None and np.isfinite(v) and abs(v - prev_v) <= STUCK_TOL
        tr.update(t=t, v=v if np.isfinite(v) else None, since=since if same else t)
        why = _plausible(q, el, v, sensors, lim)
        if why:
            _anomaly(out, "implausible", f"{q} {el}", why)
            continue
        if not np.isfinite(v):
            _anomaly(out, "missing", f"{q} {el}", "an empty or NaN value")
            continue
        if t_k - t > lim.max_age_s:
            _anomaly(out, "stale", f"{q} {el}", f"the newest reading is {t_k - t:g} s old")
            continue
        if q == "chlorine" and el in sensors.monitored and same \
                and t - tr["since"] >= lim.stuck_after_s:
            _anomaly(out, "stuck", f"{q} {el}",
                     f"at {v:g} mg/L since {clock_hm(tr['since'])}")
            continue
        tr["valid"] = t
        if q == "chlorine":
            if el in sensors.monitored:
                inp.chlorine[sensors.monitored[el]] = v
            if el in sensors.boosters:
                inp.outlet[sensors.boosters[el]] = v
        elif q == "flow":
            inp.flow[sensors.links[el]] = v
        elif q == "status":
            inp.status[sensors.links[el]] = v
        elif q == "injection":
            inp.injection[sensors.boosters[el]] = v
        elif q == "level":
            inp.level[el] = v
    for el, i in sensors.monitored.items():
        if inp.chlorine[i] is None and (el, "chlorine") not in chosen:
            _anomaly(out, "missing", f"chlorine {el}",
                     f"no reading for {clock_hm(t_k)} (the model's estimate is used)")
    for el, i in sensors.links.items():
        if inp.flow[i] is None and (el, "flow") not in chosen and f"flow|{el}" in tracker:
            _anomaly(out, "missing", f"flow {el}",
                     f"no reading for {clock_hm(t_k)} (the predicted flow is used)")
    return inp, list(out.values()), tracker
