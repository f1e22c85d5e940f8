"""The monitored nodes whose identified model misses fresh EPANET runs, and how the run
handled them (kpis.json ``model_misfit_nodes``)."""

from __future__ import annotations


def model_misfits(fit: dict, safety: dict | None = None, plan_source: str | None = None,
                  feasibility: bool = False, pinned: dict | None = None) -> list[dict]:
    """The monitored nodes whose identified model misses fresh EPANET runs (validation RMSE or
    max error past the tolerance), one record per state and node with the reason and the
    handling (kpis.json ``model_misfit_nodes``). ``safety``: the resolved safety zone (mg/L
    per node), so that the handling says what the MPC's band rows at that node really are;
    ``plan_source``: the feedforward plan's schedule (None: no plan); ``feasibility``: the
    controller computes offline feasible sets (the robust check); ``pinned``: {booster: nodes}
    the controller left out of its QPs, their boosters playing the plan (kpis.json
    ``solver.pinned_boosters``, :func:`dwqc_cli.control.trust.blind_nodes`)."""
    from dwqc_cli.planning.replay import LP_CORRECTED, LP_FAULTS
    corrected = bool(plan_source) and (plan_source.startswith(LP_CORRECTED)
                                       or plan_source == LP_FAULTS)
    blind: dict[str, list[str]] = {}
    for b, nodes in (pinned or {}).items():
        for n in nodes:
            blind.setdefault(n, []).append(b)
    out = []
    for state, f in (fit.get("states") or {}).items():
        for node, m in (f.get("missed_nodes") or {}).items():
            rec = {"state": state, "node": node, **m}
            sig = (f.get("nodes") or {}).get(node, {}).get("output_error_bound_mean_mg_L")
            if safety is not None and node in safety and sig is not None:
                eps = safety[node]
                rec["safety_zone_mg_L"], rec["output_error_bound_mg_L"] = eps, sig
                rec["handling"] = (
                    f"its output-error bound (mean {sig:.4f} mg/L) is "
                    + ("inside" if sig <= eps else "wider than")
                    + f" the {eps:.3f} mg/L safety zone of the MPC's band rows; the output-bias "
                    f"estimate corrects the miss in closed loop"
                    + (", the feedforward plan was corrected by its EPANET replay there"
                       if corrected and state == "normal" else "")
                    + ("; the robust feasibility check's model interval includes the bound"
                       if feasibility else ""))
            if state == "normal" and node in blind:
                rec["pinned_boosters"] = sorted(blind[node])
                rec["handling"] = (
                    f"its output-error bound (mean {sig if sig is not None else float('nan'):.4f}"
                    f" mg/L) is wider than its band: the MPC leaves it out and booster(s) "
                    f"{', '.join(sorted(blind[node]))} play the plan")
            out.append(rec)
    return out
