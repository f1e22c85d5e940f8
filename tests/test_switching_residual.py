"""Residual fault detection inside the DSSRFMPC closed loop against EPANET (controller on
synthetic per-state models, so no identification is needed): the pipe-17 break is assessed
within 2 control steps and the repair too; a 48 h normal run raises no alarm."""

from __future__ import annotations

import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import RFMPCSettings
from dwqc_cli.control import ControllerInputs, build_controller
from dwqc_cli.plant import read_network
from dwqc_cli.simulate import run_closed_loop

from conftest import SCENARIOS
from test_dssrfmpc import NORMAL, PIPE17, _info, _model


def _loop(name: str, hours: float):
    loaded = load_scenario(SCENARIOS / f"{name}.yaml")
    sc = loaded.scenario
    c = RFMPCSettings(mode="distributed", prediction_horizon=3600, control_horizon=3600,
                        move_blocking=6, head_blocking=0, agents="region", feasibility_every=0,
                        fault_detection={"mode": "residual", "threshold": 0.05})
    sc = sc.model_copy(update={"controller": c,
                               "time": sc.time.model_copy(update={"duration": hours * 3600})})
    n = int(hours * 12) + 20
    zs = {b: "normal" for b in NORMAL}
    models = {"normal": _model(NORMAL, "normal", n), "pipe17": _model(PIPE17, "pipe17", n)}
    states = [_info("normal", (), NORMAL, zs),
              _info("pipe17", ("pipe17",), PIPE17, {**zs, "10": "disturbed"})]
    net = read_network(sc.network)
    from dwqc_cli.pipeline import predicted_hydraulics
    predicted = predicted_hydraulics(loaded, net) if c.fault_detection.mode == "residual" else None
    ctrl = build_controller(sc, net, ControllerInputs(models=models, states=states,
                                                      predicted=predicted))
    run_closed_loop(sc, net, ctrl)
    return ctrl


def test_residual_detector_in_closed_loop_finds_break_and_repair():
    ctrl = _loop("pipe17_break_residual", 13.0)
    ev = [e for e in ctrl.supervisor.events if e["event"] == "assessed"]
    assert ev[0]["faults"] == ["pipe17"]
    assert 10 * 3600 <= ev[0]["time_s"] <= 10 * 3600 + 2 * 300
    assert ev[1]["faults"] == [] and 12 * 3600 <= ev[1]["time_s"] <= 12 * 3600 + 2 * 300
    assert len(ev) == 2
    assert any(e.get("zone") == "10" and e.get("to") == "disturbed" for e in ctrl.supervisor.events)


def test_residual_detector_in_closed_loop_no_false_alarm_48h_normal():
    ctrl = _loop("normal_residual_check", 48.0) if (SCENARIOS / "normal_residual_check.yaml").exists() \
        else None
    if ctrl is None:
        # normal.yaml with the pipe-17 state known to the detector but no fault in the plant
        loaded = load_scenario(SCENARIOS / "pipe17_break_residual.yaml")
        sc = loaded.scenario.model_copy(update={"faults": []})
        c = RFMPCSettings(mode="distributed", prediction_horizon=3600, control_horizon=3600,
                            move_blocking=6, head_blocking=0, agents="region", feasibility_every=0,
                            fault_detection={"mode": "residual", "threshold": 0.05})
        sc = sc.model_copy(update={"controller": c})
        n = 48 * 12 + 20
        zs = {b: "normal" for b in NORMAL}
        models = {"normal": _model(NORMAL, "normal", n), "pipe17": _model(PIPE17, "pipe17", n)}
        states = [_info("normal", (), NORMAL, zs),
                  _info("pipe17", ("pipe17",), PIPE17, {**zs, "10": "disturbed"})]
        net = read_network(sc.network)
        from dwqc_cli.hydraulics import operational_states
        predicted = {frozenset(o.active_faults): o.record for o in operational_states(loaded, net)}
        ctrl = build_controller(sc, net, ControllerInputs(models=models, states=states,
                                                           predicted=predicted))
        run_closed_loop(sc, net, ctrl)
    assert not [e for e in ctrl.supervisor.events if e["event"] == "assessed"]
    assert max(r for _, r in ctrl.supervisor.detector.residuals) < 0.05
    assert all(r["state"] == "normal" for r in ctrl.supervisor_rows)
