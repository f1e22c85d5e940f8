"""Fault management and supervisory switching (Algorithm 5.1) — against EPANET hydraulics."""

from __future__ import annotations

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import ConstantSettings
from dwqc_cli.control import build_controller
from dwqc_cli.control.supervisor import OracleDetector, ResidualDetector, Supervisor
from dwqc_cli.plant import read_network, simulate_hydraulics
from dwqc_cli.simulate import run_closed_loop

from conftest import SCENARIOS


class _M:
    def __init__(self, flow):
        self.flow = flow


def _zone_states(faults):
    return {"10": "disturbed" if "pipe17" in faults else "normal", "5": "normal"}


def test_oracle_and_soft_switch_timeline_of_thesis_6_4():
    sc = load_scenario(SCENARIOS / "pipe17_break.yaml").scenario
    sup = Supervisor(zones=["5", "10"], zone_states=_zone_states,
                     detector=OracleDetector(sc.faults, 300.0, delay_steps=1), steps=2,
                     hold_steps=1, mode="soft")
    seen = {}
    for k in range(int(14 * 12) + 1):
        t = k * 300.0
        seen[t] = sup.update(k, t, None)
    h = lambda hh, mm=0: hh * 3600.0 + mm * 60.0  # noqa: E731
    z = lambda t: seen[t]["10"]  # noqa: E731
    assert z(h(10)).state == "normal" and z(h(10)).phase == "steady"
    assert z(h(10, 5)).state == "disturbed" and z(h(10, 5)).phase == "hold"
    assert z(h(10, 10)).phase == "blend" and z(h(10, 10)).omega == pytest.approx(1 / 3)
    assert z(h(10, 15)).phase == "blend" and z(h(10, 15)).omega == pytest.approx(2 / 3)
    assert z(h(10, 20)).phase == "steady" and z(h(10, 20)).omega == 1.0
    assert z(h(12, 5)).state == "normal" and z(h(12, 5)).previous == "disturbed"
    assert z(h(12, 20)).phase == "steady" and z(h(12, 20)).state == "normal"
    # zone 5 changes model too (the network changed) but stays normal
    assert all(s["5"].state == "normal" for s in seen.values())
    kinds = [(e.get("zone"), e["event"]) for e in sup.events]
    assert ("10", "switch") in kinds and ("10", "engaged") in kinds


def test_hard_switch_engages_after_the_hold_step():
    sc = load_scenario(SCENARIOS / "pipe17_break.yaml").scenario
    sup = Supervisor(zones=["10"], zone_states=_zone_states,
                     detector=OracleDetector(sc.faults, 300.0, 1), mode="auto",
                     sets_intersect=lambda z, a, b: True)
    out = [sup.update(k, k * 300.0, None)["10"] for k in range(125)]
    assert out[121].phase == "hold" and out[122].phase == "steady" and out[122].omega == 1.0
    assert any(e.get("switching") == "hard" for e in sup.events)


@pytest.fixture(scope="module")
def hydraulics():
    sc = load_scenario(SCENARIOS / "pipe17_break.yaml").scenario
    net = read_network(sc.network)
    kw = dict(duration_s=sc.time.duration, control_step_s=300.0, network=net)
    normal = simulate_hydraulics(net.path, [], **kw)
    broken = simulate_hydraulics(net.path, list(sc.faults), hold=True, **kw)
    return sc, net, {frozenset(): normal, frozenset({"pipe17"}): broken}


def _flows(name):
    sc = load_scenario(SCENARIOS / f"{name}.yaml").scenario
    sc = sc.model_copy(update={"controller": ConstantSettings()})
    net = read_network(sc.network)
    rec = run_closed_loop(sc, net, build_controller(sc, net))
    return rec.times, rec.flow


def test_residual_detector_finds_the_pipe17_break_within_two_steps(hydraulics):
    _, _, predicted = hydraulics
    det = ResidualDetector(predicted, threshold=0.05)
    times, flow = _flows("pipe17_break")
    known = [det.update(t, _M(q)) for t, q in zip(times, flow)]
    first = next(t for t, s in zip(times, known) if s)
    assert 10 * 3600 <= first <= 10 * 3600 + 2 * 300
    cleared = next(t for t, s in zip(times, known) if t > first and not s)
    assert 12 * 3600 <= cleared <= 12 * 3600 + 2 * 300
    assert all(s == frozenset({"pipe17"}) for t, s in zip(times, known) if first <= t < 12 * 3600)
    assert not any(s for t, s in zip(times, known) if t < 10 * 3600 or t > cleared)


def test_residual_detector_has_no_false_alarm_over_the_48h_normal_run(hydraulics):
    _, _, predicted = hydraulics
    det = ResidualDetector(predicted, threshold=0.05)
    times, flow = _flows("normal")
    assert not any(det.update(t, _M(q)) for t, q in zip(times, flow))
    assert max(r for _, r in det.residuals) < 0.05


def test_residual_detector_finds_a_closed_link_its_drifted_prediction_hides(hydraulics):
    """A break whose fault-state prediction (the fault held from t = 0) has drifted from the
    plant explains the measured flows worse than the normal one (Net3, pipe 60): the residual
    comparison alone never declares it; the closed link's own signature (no flow where the
    normal prediction has flow) does, within two steps, and the repair clears it."""
    _, net, predicted = hydraulics
    j = net.link_index("17")
    import dataclasses
    rec = predicted[frozenset({"pipe17"})]
    drifted = {**predicted, frozenset({"pipe17"}): dataclasses.replace(rec, flow=rec.flow * 3.0)}
    times, flow = _flows("pipe17_break")
    plain = ResidualDetector(drifted, threshold=0.05)
    assert not any(plain.update(t, _M(q)) for t, q in zip(times, flow))
    det = ResidualDetector(drifted, threshold=0.05, closed={"pipe17": j})
    known = [det.update(t, _M(q)) for t, q in zip(times, flow)]
    first = next(t for t, s in zip(times, known) if s)
    assert 10 * 3600 <= first <= 10 * 3600 + 2 * 300
    cleared = next(t for t, s in zip(times, known) if t > first and not s)
    assert 12 * 3600 <= cleared <= 12 * 3600 + 2 * 300
