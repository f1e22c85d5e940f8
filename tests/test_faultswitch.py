"""Centralized and decentralized RFMPC switch to the identified fault-state models at the
fault's assessment, softly, and back after the repair (control.faultswitch), on the synthetic
per-state models of tests/test_dssrfmpc.py: pipe 17's break hands nodes 9 and 12 to booster
8, which controls nothing in the normal state."""

from __future__ import annotations

import numpy as np
import pytest

from dwqc_cli.control.faultswitch import FaultSwitched
from dwqc_cli.plant import read_network

from conftest import INP, ROOT
from test_dssrfmpc import BOOSTERS, NODES, _run


@pytest.fixture(scope="module")
def net():
    return read_network(INP)


def _rows(ctrl, zone, h, m=0):
    t = h * 3600.0 + m * 60.0
    return next(r for r in ctrl.faulted.supervisor_rows if r["zone"] == zone and r["time_s"] == t)


@pytest.mark.parametrize("mode,zone", [("decentralized", "10"), ("centralized", None)])
def test_mode_switches_to_the_fault_state_model_softly_and_back(net, mode, zone):
    ctrl, u, ys = _run("pipe17_break", hours=13.0, network=net, mode=mode,
                       switching={"mode": "soft"})
    ctrl = getattr(ctrl, "inner", ctrl)              # (under the governor)
    assert isinstance(ctrl, FaultSwitched)
    zone = zone or ctrl.faulted.agents[0]
    if mode == "centralized":
        assert ctrl.faulted.agents == [zone] and "8" in zone.split("+")
    # the fault (10:00) is assessed at 10:05: hold, blend at 1/3 and 2/3, the fault state's
    # controller alone from 10:20; the repair (12:00) the same way back
    assert _rows(ctrl, zone, 10, 5)["phase"] == "hold"
    assert _rows(ctrl, zone, 10, 10)["phase"] == "blend"
    assert _rows(ctrl, zone, 10, 10)["omega"] == pytest.approx(1 / 3)
    assert _rows(ctrl, zone, 11)["controller"] == "pipe17"
    assert _rows(ctrl, zone, 12, 10)["phase"] == "blend"
    assert [h["to"] for h in ctrl.handovers] == ["normal", "faulted", "normal"]
    assert ctrl.handovers[1]["time_s"] == pytest.approx(10 * 3600 + 300)
    assert 12 * 3600 + 300 < ctrl.handovers[2]["time_s"] <= 12 * 3600 + 1500
    # booster 8 (no node in the normal state) serves 9 and 12 through the fault
    j8 = BOOSTERS.index("8")
    assert np.allclose(u[:10 * 12, j8], u[0, j8])
    assert abs(u[11 * 12, j8] - u[0, j8]) > 1e-3
    fault = ys[int(10.5 * 12):12 * 12][:, [NODES.index("9"), NODES.index("12")]]
    assert np.all((fault >= 0.25 - 1e-3) & (fault <= 0.35 + 1e-3))
    # the records of both controllers reach the run's outputs
    out = ctrl.outputs()
    assert "states.parquet" in out.tables and out.kpis["operational_state_events"]
    assert ctrl.stats["fault_states"]["steps"] > 0
    # ... but no cooperation record: these agents exchange no plans (one sweep a step)
    assert "cooperation.parquet" not in out.tables
    assert not any(k.startswith("cooperation_") for k in out.solver)


def test_decentralized_agents_the_fault_leaves_normal_keep_the_normal_controller(net):
    """During pipe 17's break only booster 10's zone is disturbed: in decentralized mode the
    other agents' boosters apply the normal-state controller's values (their model is the one
    identified for their water), the disturbed zone's the fault-state controller's."""
    ctrl, u, _ = _run("pipe17_break", hours=11.0, network=net, mode="decentralized",
                      switching={"mode": "soft"})
    ctrl = getattr(ctrl, "inner", ctrl)
    assert ctrl.selective
    k = int(10.75 * 12)                             # inside the break, after the blend
    status = {r["zone"]: r for r in ctrl.faulted.supervisor_rows
              if r["time_s"] == k * 300.0}
    normal = [a for a, r in status.items() if r["state"] == "normal" and r["phase"] == "steady"]
    disturbed = [a for a, r in status.items() if r["state"] != "normal"]
    assert normal and disturbed
    kept = ctrl.stats["fault_states"]["kept_normal_steps"]
    for a in normal:
        assert all(kept.get(b, 0) > 0 for b in ctrl.faulted.agent_boosters[a]), (a, kept)
    for a in disturbed:
        assert all(kept.get(b, 0) == 0 for b in ctrl.faulted.agent_boosters[a]), (a, kept)


def test_a_fault_state_keeps_the_plans_inputs_as_its_anchor_with_the_bands_reference():
    """The plan was judged under the declared faults, playing its inputs through them: a fault
    state's QPs keep those inputs as the anchor (before: the constant dose, which held
    ky10's I-Pump-6 at 0.05-0.08 mg/L for 20 h of an open break with its nodes far below the
    band: 0.343 in band against constant dosing's 0.405; now 0.425) with weights.u (or
    weights.u_fault), but track the band's reference, not the plan's fault-free response,
    and have no plan band rows."""
    from types import SimpleNamespace as NS

    from dwqc_cli.config import load_scenario
    from dwqc_cli.config.models import RFMPCSettings, Weights
    from dwqc_cli.control.zone import Zone, zone_settings
    assert Weights(u=10.0).of_state(True) == 10.0 and Weights(u=10.0).of_state(False) == 10.0
    assert Weights(u=10.0, u_fault=2.0).of_state(True) == 2.0
    assert Weights(u=10.0, u_fault=2.0).of_state(False) == 10.0
    sc = load_scenario(ROOT / "scenarios" / "pipe17_break.yaml").scenario
    z = Zone("z", (sc.booster_ids[0],), (sc.monitored_ids[0],))
    eps = {n: 0.03 for n in sc.monitored_ids}
    K, B, M = 20, len(sc.booster_ids), len(sc.monitored_ids)
    u = np.full((K, B), 0.41)
    y = np.full((K + 1, M), 0.27)
    plan = NS(u=u, u_model=None, y=y)
    c = RFMPCSettings(weights=Weights(u=10.0, u_fault=3.0), feedforward="plant_schedule")
    normal = zone_settings(sc, c, z, eps, plan=plan)
    fault = zone_settings(sc, c, z, eps, plan=plan, faulted=True)
    assert np.allclose(normal.u_plan, 0.41) and np.allclose(fault.u_plan, 0.41)
    assert normal.u_weight == 10.0 and fault.u_weight == 3.0
    assert np.allclose(normal.ref_plan[-1], 0.27)              # the plan's response
    assert np.allclose(fault.ref_plan, normal.reference)       # the band's reference
    assert fault.plan_lo is None and fault.plan_hi is None
