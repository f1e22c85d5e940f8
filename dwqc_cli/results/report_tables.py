"""The report's tables: a run's summary, KPI tables (per node, per booster, the yardsticks),
nodes the boosters cannot serve, and the details folded away at the end (the controller's
safety margin in plain words, solver statistics, per-zone table, run stages, event records).
Shares are shown in %, times as clock times."""

from __future__ import annotations

from typing import Any

import numpy as np

from dwqc_cli.results.report_data import RunData, event_tables
from dwqc_cli.results.report_headline import controller_text, fault_text, network_name
from dwqc_cli.results.report_html import esc_html as _e
from dwqc_cli.results.report_html import fmt, pct, share, table
from dwqc_cli.results.story import clock, duration_text, margin_note, plan_note


def summary(run: RunData) -> str:
    sc, k = run.scenario, run.kpis
    tm = sc.get("time") or {}
    items = [
        ("network", network_name(sc)),
        ("controller", controller_text(sc, k)),
        ("duration", f"{duration_text(run.duration_h)}, control step "
                     f"{duration_text(float(tm.get('control_step', 0)) / 3600)}"),
        ("evaluation window", " – ".join(clock(h, end=i == 1)
                                   for i, h in enumerate(k.get("evaluation_window_h", [])))),
        ("boosters", ", ".join(run.boosters) or "–"),
        ("monitored", ", ".join(run.monitored) or "–"),
        ("safety zone", f"±{run.safety_zone:g} mg/L (tightened band)"),
        ("faults", "; ".join(fault_text(f) for f in run.faults) or "none"),
        ("run directory", str(run.display_dir or run.path)),
    ]
    return "<dl>" + "".join(f"<dt>{_e(a)}</dt><dd>{_e(b)}</dd>" for a, b in items) + "</dl>"


def kpi_tables(run: RunData) -> str:
    k = run.kpis
    base = run.baseline.in_band_fraction if run.baseline is not None else {}
    const = (k.get("constant_dosing") or {}).get("in_band_fraction") or {}
    rows = []
    for n in run.monitored:
        c = (k.get("chlorine_mg_L") or {}).get(n, {})
        lo, hi = run.band[n]
        row = [n, f"{lo:g}–{hi:g}", share((k.get("in_band_fraction") or {}).get(n))]
        if const:
            row.append(pct(const.get(n)))
        if base:
            row.append(pct(base.get(n)))
        rows.append(row + [pct((k.get("below_band_fraction") or {}).get(n)),
                           pct((k.get("above_band_fraction") or {}).get(n)),
                           c.get("min"), c.get("mean"), c.get("max")])
    head = (["monitored node", "band mg/L", "in band"]
            + (["in band at constant dosing"] if const else [])
            + (["in band without control"] if base else []))
    per_node = table(head + ["below band", "above band", "min mg/L", "mean mg/L", "max mg/L"],
                      rows)
    overall_rows = [
        ["in band, all monitored nodes", share(k.get("in_band_fraction_overall"))],
        [f"in the tightened band (±{run.safety_zone:g} mg/L)",
         share(k.get("tightened_band_fraction_overall"))],
    ]
    if run.baseline is not None:
        overall_rows.append(["in band without control (uncontrolled baseline)",
                             pct(run.baseline.in_band_fraction_overall)])
    overall_rows += [
        ["control steps in the evaluation window", k.get("steps_in_window")],
        ["chlorine injected (kg)", k.get("chlorine_injected_kg")],
        ["largest injection step in the evaluation window (mg/L)",
         k.get("max_injection_step_in_window_mg_L")],
        ["largest injection step, start-up included (mg/L)", k.get("max_injection_step_mg_L")],
        ["EPANET warnings", k.get("plant_warnings")],
    ]
    overall_rows += _yardstick_rows(k)
    overall = table(["KPI", "value"], overall_rows)
    per_booster = ""
    kg = k.get("chlorine_injected_kg_per_booster") or {}
    if kg:
        bounds = run.bounds
        zoneless = set(run.zoneless_boosters)
        per_booster = table(
            ["booster", "type", "bounds mg/L (MASS: mg/min)", "injected kg",
             "controls (normal state)"],
            [[b, bounds.get(b, (0, 0, "?"))[2],
              f"{bounds[b][0]:g}–{bounds[b][1]:g}" if b in bounds else "–", v,
              "no monitored node" if b in zoneless else
              (", ".join((run.zones or {}).get(b, [])) or "–")] for b, v in kg.items()])
    return (f"<h3>KPIs</h3>{overall}<h3>Per monitored node</h3>{per_node}"
            + (f"<h3>Per booster</h3>{per_booster}" if per_booster else ""))


def _yardstick_rows(k: dict) -> list[list]:
    """The IJCAI-25 challenge metrics and the gap to the clairvoyant schedule, where kpis.json
    has them."""
    rows = []
    ch = k.get("challenge_metrics") or {}
    if ch:
        rows += [["challenge: cost of control (sum of the booster values over the control "
                  "steps, mg/L x steps, unit-free; the mass is the chlorine injected above)",
                  f"{ch.get('cost_injection_sum', 0):.1f}"],
                 ["challenge: smoothness (max over boosters of mean |du|, mg/L)",
                  ch.get("smoothness_mg_L_per_step")],
                 ["challenge: bound violation (mean per node-step, mg/L)",
                  ch.get("bound_violation_mg_L")],
                 ["challenge: fairness (max - min of per-node mean violation, mg/L)",
                  ch.get("fairness_mg_L")]]
    gap = k.get("gap_to_clairvoyant")
    if gap:
        rows += [["in band, clairvoyant schedule of this plant (yardstick"
                  + ("" if gap.get("upper_bound", True) else
                     "; with SETPOINT boosters an approximation, not an upper bound") + ")",
                  pct(gap.get("clairvoyant_in_band_fraction"))],
                 ["gap to clairvoyant (its in-band share minus this run's)",
                  pct(gap.get("gap"))],
                 ["chlorine injected by the clairvoyant schedule (kg)",
                  gap.get("clairvoyant_chlorine_kg")]]
    return rows


def unserved_records(run: RunData) -> tuple[list[dict], list[dict]]:
    """kpis.json's unserved nodes: (nodes no booster can serve in the normal state, with the
    reason; nodes of emergency zones left unserved during a fault, with when and how long)."""
    un = run.kpis.get("unserved_nodes")
    if not isinstance(un, list):
        return [], []
    recs = [u for u in un if isinstance(u, dict)]
    return ([u for u in recs if "from_h" not in u], [u for u in recs if "from_h" in u])


def unserved(run: RunData) -> str:
    never, during = unserved_records(run)
    out = ""
    if never:
        out += ("<h3>Nodes the boosters cannot serve</h3><p class=\"note\">Found from "
                "the partition and the models of the normal state, all or part of the time, and checked "
                "against the EPANET runs: a node-step a run held in band is not claimed."
                + (" Where a fault acts before or during those hours the detail names it: the "
                   "normal-state models do not describe the network under a fault."
                   if any(u.get("faults") for u in never) else "") + "</p>"
                + table(["node", "reason", "detail"],
                        [[u.get("node"), u.get("reason"), u.get("detail")] for u in never]))
    if during:
        rows = [[u.get("node"), u.get("zone"), u.get("state"), clock(u.get("from_h")),
                 duration_text(float(u.get("duration_h") or 0)),
                 duration_text(float(u.get("out_of_band_h") or 0))] for u in during]
        out += ("<h3>Unserved nodes</h3><p class=\"note\">Monitored nodes of an emergency zone "
                "that no booster could serve, and for how long.</p>"
                + table(["node", "zone", "state", "from", "for", "out of band"], rows))
    return out


def _record_value(key: str, v: Any) -> Any:
    if key == "time_h" and isinstance(v, (int, float)):
        return clock(v)
    if isinstance(v, list):
        return ", ".join(str(x) for x in v) or "–"
    return v


def _event_tables(run: RunData) -> str:
    """The event records of kpis.json (clock times, lists as text)."""
    out = ""
    for key, rows in event_tables(run.kpis).items():
        if any("time_s" in r for r in rows):
            rows = [{"time_h": r["time_s"] / 3600.0, **{c: v for c, v in r.items()
                                                         if c not in ("time_s", "time_h")}}
                    for r in rows]
        cols = list(dict.fromkeys(c for r in rows for c in r))
        head = ["time" if c == "time_h" else c.replace("_", " ") for c in cols]
        out += f"<h3>{_e(key.replace('_', ' '))}</h3>" + table(
            head, [[_record_value(c, r.get(c)) for c in cols] for r in rows[:500]])
        if len(rows) > 500:
            out += f'<p class="note">{len(rows) - 500} more rows in kpis.json</p>'
    return out


SOLVER_WORDS = {"steps": "optimisation solves (QPs)", "median_ms": "solve time, median (ms)",
                "p95_ms": "solve time, 95th percentile (ms)", "max_ms": "solve time, max (ms)",
                "mean_iterations": "solver iterations per solve, mean",
                "infeasible_steps": "control steps whose plan let the safety margin shrink",
                "infeasible_steps_next_hour": "of them, steps where it shrank within the next "
                                              "hour",
                "controller_step_median_ms": "controller step, median (ms)",
                "controller_step_p95_ms": "controller step, 95th percentile (ms)",
                "controller_total_s": "controller time, total (s)"}


def _nested_text(v: Any) -> str:
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_nested_text(x)}" for k, x in v.items()) or "–"
    if isinstance(v, list):
        if len(v) > 12 and all(isinstance(x, (int, float)) for x in v):   # a per-step series
            a = np.asarray(v, dtype=float)
            return (f"median {fmt(float(np.median(a)))}, p95 {fmt(float(np.percentile(a, 95)))}, "
                    f"max {fmt(float(a.max()))} ({a.size} values)")
        return ", ".join(_nested_text(x) for x in v) or "–"
    return fmt(v)


def details(run: RunData) -> str:
    """The plan and the safety margin in plain words, solver statistics, per-zone solver
    table, stage times, event records: folded away at the end of the run's section."""
    s = run.kpis.get("solver") or {}
    notes = (plan_note(run.kpis),
             margin_note(run.kpis, control_steps=max(len(run.chlorine.t_h) - 1, 0)))
    intro = "".join(f'<p class="explain">{_e(n)}</p>' for n in notes if n)
    rows = [[SOLVER_WORDS.get(key, key.replace("_", " ")), v] for key, v in s.items()
            if not isinstance(v, (list, dict))]
    rows += [[key.replace("_", " "), _nested_text(v)] for key, v in s.items()
             if isinstance(v, dict) and key != "states"]
    out = intro + "<h3>Controller and solver</h3>" + table(["statistic", "value"], rows)
    if isinstance(s.get("states"), dict):
        out += "<h3>Operational states the controller was built for</h3>" + table(
            ["state", "faults", "zone states"],
            [[name, ", ".join(d.get("faults") or []) or "none",
              _nested_text(d.get("agent_state") or {})] for name, d in s["states"].items()
             if isinstance(d, dict)])
    st = run.states
    if st is not None and not st.empty:
        zrows = []
        for z, d in st.groupby("zone", sort=False):
            it = d["iterations"] if "iterations" in d.columns else None
            changes = int((d["state"] != d["state"].shift()).sum()) - 1
            zrows.append([z, len(d), changes,
                          float(it.mean()) if it is not None else None,
                          float(it.max()) if it is not None else None,
                          ", ".join(sorted(d["controller"].astype(str).unique()))
                          if "controller" in d.columns else "–"])
        out += "<h3>Per zone</h3>" + table(
            ["zone", "steps", "state changes", "mean iterations", "max iterations", "controllers"],
            zrows)
    if run.manifest:
        m = run.manifest
        stages = m.get("stages_s") or {}
        out += "<h3>Run</h3>" + table(["", "value"], [
            ["wall time (s)", m.get("wall_s")], ["peak memory (MB)", m.get("peak_rss_MB")],
            ["dwqc", m.get("dwqc_version")], ["EPANET", m.get("epanet_version")],
            *[[f"stage: {a.removesuffix('_s').replace('_', ' ')} (s)", b]
              for a, b in stages.items()]])
    out += _event_tables(run)
    return (f'<details class="more"><summary>Controller, solver, run and event details'
            f"</summary>{out}</details>")
