"""Is EPANET's hydraulic solution physical? Negative junction pressures, mostly.

Under demand-driven analysis (DDA, the usual .inp setting) EPANET delivers every demand
whatever the pressure, so a network whose sources cannot supply its demands shows negative
pressures instead of failing: the flows, travel times and chlorine that follow are those of
water that cannot be there. :func:`pressure_check` reads a pressure record and says so, with
the counts, the worst value and the fix (EPANET's pressure-driven demand model, the scenario
option ``hydraulics: {demand_model: PDA}``, or correcting the .inp). kpis.json keeps it under
``hydraulics``; ``dwqc scenario new``, ``validate``, ``simulate`` and the report say it first.
"""

from __future__ import annotations

from typing import Any

import numpy as np

NEGATIVE_TOLERANCE = 0.01
"""A junction pressure below ``-NEGATIVE_TOLERANCE`` (m or psi) counts as negative: EPANET's
head balance leaves a few mm of noise around zero at junctions that just drain."""


DIVERGED = 1e4
"""A junction pressure below ``-DIVERGED`` (m or psi: far below any network's vacuum) is not
a network short of water but a hydraulic solution that diverged (EPANET printed -6.8e35 m on
hanoi-exeter)."""

NO_FLOW_SHARE = 1e-3
"""Every link's flow below this share of the junctions' total base demand at every step: no
water moves (a pressure-driven network whose heads cannot push any to its demands)."""


def pressure_check(pressure: np.ndarray, network: Any, demand_model: str = "DDA",
                   flow: np.ndarray | None = None, cut_off: np.ndarray | None = None) -> dict:
    """The ``hydraulics`` block of kpis.json from a pressure record.

    Parameters
    ----------
    pressure : (T, N) array
        Node pressures per recorded step, in the network's pressure unit (m for SI flow units,
        psi for US ones), columns in the network's node order.
    network : :class:`~dwqc_cli.plant.Network`
        The network (node types and units).
    demand_model : "DDA" or "PDA"
        EPANET's demand model in that run (the fix named in ``message`` depends on it).
    flow : (T, L) array, optional
        Link flows of the same run, in the network's flow units: where no link carries
        more than ``NO_FLOW_SHARE`` of the junctions' base demand at any step, nothing is
        delivered and the run is not physical either (``no_flow``).
    cut_off : (T, N) bool array, optional
        Nodes a fault cuts off from every reservoir and tank at that step
        (:func:`fault_cut_off`): no water reaches them, EPANET's pressures there mean nothing
        (a demand-driven solve diverges on them), so they are left out of the check and
        counted in ``cut_off_junctions`` (0 without).

    Returns
    -------
    dict
        ``physical`` (bool), ``negative_pressure_junctions`` (junctions below zero at any
        step), ``junctions``, ``min_pressure`` (lowest junction pressure, m or psi; negative is
        below zero), ``pressure_unit`` ("m" or "psi"), ``steps_negative`` (steps with any
        junction below zero) and ``message`` (one plain sentence, with the fix when it is not
        physical).
    """
    junctions = np.array([t == "junction" for t in network.node_types])
    unit = network.pressure_units
    p = np.asarray(pressure, dtype=float)
    if p.ndim != 2 or not junctions.any() or p.shape[0] == 0:
        return {"physical": True, "negative_pressure_junctions": 0,
                "junctions": int(junctions.sum()), "min_pressure": float("nan"),
                "pressure_unit": unit, "steps_negative": 0, "cut_off_junctions": 0,
                "message": "no junction pressures recorded."}
    pj = p[:, junctions]
    n_cut = 0
    if cut_off is not None and np.shape(cut_off) == p.shape:
        cj = np.asarray(cut_off, bool)[:, junctions]
        n_cut = int(cj.any(axis=0).sum())
        pj = np.where(cj, np.nan, pj)
    neg = pj < -NEGATIVE_TOLERANCE
    n_bad = int(neg.any(axis=0).sum())
    steps = int(neg.any(axis=1).sum())
    low = float(np.nanmin(pj)) if np.isfinite(pj).any() else float("nan")
    n_j = int(junctions.sum())
    out = {"physical": n_bad == 0, "negative_pressure_junctions": n_bad, "junctions": n_j,
           "min_pressure": round(low, 3), "pressure_unit": unit, "steps_negative": steps,
           "cut_off_junctions": n_cut}
    base = float(np.clip(np.asarray(network.base_demand, float)[junctions], 0, None).sum())
    if flow is not None and np.size(flow) and base > 0:
        top = float(np.nanmax(np.abs(np.asarray(flow, float))))
        if top < NO_FLOW_SHARE * base:
            out.update(physical=False, no_flow=True, max_flow=top)
    out["message"] = hydraulics_message(out, demand_model, total_steps=p.shape[0])
    return out


def hydraulics_message(check: dict, demand_model: str = "DDA", total_steps: int | None = None
                       ) -> str:
    """One plain sentence for a :func:`pressure_check` result: what is wrong and the fix."""
    unit = check["pressure_unit"]
    if check.get("no_flow"):
        pda = (" (pressure-driven demands: the heads cannot push water to them)"
               if demand_model == "PDA" else "")
        return (f"EPANET moves no water: no link carries more than {check['max_flow']:.2g} "
                f"(flow units) at any step, so nothing reaches the demands and no chlorine "
                f"travels{pda}; correct the .inp (junction elevations, tank and reservoir "
                "levels, pump curves, closed links).")
    cut = check.get("cut_off_junctions", 0)
    one = cut == 1
    left = (f", leaving out the {cut} junction{'' if one else 's'} a fault cuts off from every "
            f"source (no water reaches {'it' if one else 'them'} then; EPANET's pressures there "
            f"mean nothing)" if cut else "")
    if check["physical"]:
        return (f"EPANET's hydraulics are physical: no junction pressure below zero (lowest "
                f"{check['min_pressure']:.1f} {unit}){left}.")
    of = f" of {total_steps}" if total_steps else ""
    low = check["min_pressure"]
    if low < -DIVERGED:
        return (f"EPANET's hydraulic solution diverged: pressures down to {low:.3g} {unit} at "
                f"{check['negative_pressure_junctions']} of {check['junctions']} junctions "
                f"({check['steps_negative']}{of} steps){left}, so no flow, travel time or chlorine "
                "computed on it means anything; correct the .inp (junction elevations, "
                "demands, pump curves, tank and reservoir levels, closed or missing links).")
    what = (f"negative pressure at {check['negative_pressure_junctions']} of "
            f"{check['junctions']} junctions (down to {low:.1f} {unit}, at "
            f"{check['steps_negative']}{of} steps){left}")
    if demand_model == "PDA":
        return (f"Even with pressure-driven demands EPANET gives {what}, so the flows and "
                "chlorine there are not physical: correct the .inp (junction elevations, "
                "demands, pump curves, tank and reservoir levels).")
    return (f"EPANET's demand-driven hydraulics give {what}: the network cannot deliver its "
            "demands, so the flows and chlorine there are not physical; add 'hydraulics: "
            "{demand_model: PDA}' to the scenario (EPANET's pressure-driven demands) or correct "
            "the .inp (junction elevations, demands, pump curves, tank and reservoir levels).")


def scenario_hydraulics(scenario: Any, network: Any) -> dict:
    """:func:`pressure_check` of the scenario's fault-free plant: one EPANET hydraulic run
    over the scenario's duration (cached in memory with the operational states), before any
    control. Returns the check; an EPANET failure is raised as :class:`PlantError`."""
    from dwqc_cli.config.checks import resolved_duration
    from dwqc_cli.errors import PlantError
    from dwqc_cli.hydraulics.states import state_hydraulics
    st = state_hydraulics(network, [], duration_s=resolved_duration(scenario, network),
                          control_step_s=float(scenario.time.control_step), scenario=scenario,
                          name="normal")
    if st.record is None:
        raise PlantError(f"EPANET cannot solve the network's hydraulics: {st.error}",
                         fix="correct the .inp")
    return pressure_check(st.record.pressure, network, scenario.hydraulics.demand_model,
                          st.record.flow)


def fault_cut_off(times: np.ndarray, faults, states, n_nodes: int) -> np.ndarray:
    """(T, N) bool: the nodes the faults active at each of ``times`` cut off from every
    reservoir and tank.

    Parameters
    ----------
    times : (T,) array
        Record times, s.
    faults : sequence of faults
        The scenario's faults (id, start, end: :func:`dwqc_cli.config.units.active_between`
        says when each is on).
    states : sequence of OperationalState
        The scenario's operational states (:func:`dwqc_cli.hydraulics.operational_states`):
        a state's ``isolated`` mask (its faults held over the whole run) names the nodes its
        faults cut off; those the fault-free state cuts off at some hour itself are not
        counted. They are taken as cut off while every fault of the state is on (two breaks
        that isolate a node only together: while both are).
    n_nodes : int
    """
    from dwqc_cli.config.units import active_between
    t = np.asarray(times, float)
    out = np.zeros((t.size, n_nodes), dtype=bool)
    active = {f.id: np.array([active_between(f.start, f.end, x) for x in t], dtype=bool)
              for f in faults}
    base = np.zeros(n_nodes, bool)
    for st in states:
        if not st.active_faults and st.isolated is not None:
            base |= np.asarray(st.isolated, bool).any(axis=0)
    for st in states:
        if not st.active_faults or st.isolated is None or \
                any(f not in active for f in st.active_faults):
            continue
        cut = np.asarray(st.isolated, bool).any(axis=0) & ~base
        if cut.any():
            when = np.logical_and.reduce([active[f] for f in st.active_faults])
            out[when] |= cut
    return out


def run_hydraulics(loaded: Any, network: Any, record: Any) -> dict:
    """kpis.json ``hydraulics`` of a closed-loop run's plant (``record``: its RunRecord):
    :func:`pressure_check` with the nodes a fault cuts off from every source left out while
    it is on (the operational states are EPANET runs the partition and the detector already
    made, kept in memory)."""
    from dwqc_cli.config.models import PLANT_FAULTS
    sc = getattr(loaded, "scenario", loaded)
    plant = [f for f in sc.faults if f.type in PLANT_FAULTS]
    cut = None
    if plant:
        from dwqc_cli.hydraulics.states import operational_states
        cut = fault_cut_off(record.times, plant, operational_states(loaded, network),
                            network.n_nodes)
    return pressure_check(record.pressure, network, sc.hydraulics.demand_model, record.flow,
                          cut_off=cut)
