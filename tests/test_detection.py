"""Residual fault detection of pipe breaks on Net3 against EPANET, in the closed loop's plant.

The detector watches the plant's measurements (flows, node heads) exactly as the DSSRFMPC's
supervisor reads them, with constant dosing in the loop (no identification needed). The pipe
is 101, the main leaving the Lake pump, which runs 1-15 h and 25-39 h (Net3's controls): a
break or a repair while the pump is off leaves the pipe carrying nothing either way."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import ConstantSettings, PipeBreak, RFMPCSettings, Uncertainty
from dwqc_cli.control import build_controller
from dwqc_cli.control.supervisor import residual_detector
from dwqc_cli.plant import read_network, simulate_hydraulics
from dwqc_cli.simulate import run_closed_loop

from conftest import SCENARIOS

DT = 300.0


class _Watch:
    """Constant dosing in the loop; every measurement goes to the detector first."""

    def __init__(self, inner, detector):
        self.inner, self.detector = inner, detector
        self.known: list[tuple[float, frozenset]] = []
        self.read: list[tuple[float, np.ndarray, np.ndarray]] = []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def make_step(self, time_s, m):
        self.known.append((time_s, self.detector.update(time_s, m)))
        self.read.append((time_s, np.array(m.flow), np.array(m.head)))
        return self.inner.make_step(time_s, m)


def _run(start_h: float, end_h: float, hours: float = 24.0, plant_faults: bool = True,
         demand: float = 0.0, link: str = "101", seed: int = 1, inp: Path | None = None):
    """(watch, predicted, scenario, network): the ``link`` break as the detector's candidate
    (its state held from t = 0, as the pipeline predicts it), the plant with the break (or
    fault-free) and demands off by +-``demand``; ``inp`` replaces the network."""
    base = load_scenario(SCENARIOS / "net3.yaml").scenario
    if inp is not None:
        base = base.model_copy(update={"network": str(inp)})
    brk = PipeBreak(id="brk", type="pipe_break", link=link, start=start_h * 3600,
                    end=end_h * 3600)
    sc = base.model_copy(update={
        "faults": [brk], "controller": RFMPCSettings(fault_detection={"mode": "residual"}),
        "time": base.time.model_copy(update={"duration": hours * 3600})})
    net = read_network(sc.network)
    kw = dict(duration_s=hours * 3600, control_step_s=DT, network=net, scenario=sc)
    predicted = {frozenset(): simulate_hydraulics(net.path, [], **kw),
                 frozenset({"brk"}): simulate_hydraulics(net.path, [brk], hold=True, **kw)}
    plant = sc.model_copy(update={"faults": [brk] if plant_faults else [],
                                  "controller": ConstantSettings(),
                                  "uncertainty": Uncertainty(demand=demand, seed=seed)})
    watch = _Watch(build_controller(plant, net), residual_detector(sc, net, predicted))
    run_closed_loop(plant, net, watch)
    return watch, predicted, sc, net


def _changes(watch):
    out, last = [], frozenset()
    for t, s in watch.known:
        if s != last:
            out.append((t / 3600.0, sorted(s)))
            last = s
    return out


def test_repair_is_seen_although_the_repaired_pipe_carries_nothing():
    """Break 10-16 h; the pump stops at 15 h, so after the repair the pipe reads no flow,
    as it did broken: its ends' heads, apart while it is shut, meet again at the repair.
    (Before: the break stayed declared until the pump restarted at 25 h.)"""
    watch, *_ = _run(10.0, 16.0)
    ch = _changes(watch)
    assert ch[0][1] == ["brk"] and 10.0 <= ch[0][0] <= 10.0 + 2 * DT / 3600
    assert ch[1][1] == [] and 16.0 <= ch[1][0] <= 16.0 + 2 * DT / 3600
    assert len(ch) == 2


def test_break_of_a_pipe_carrying_nothing_is_seen_when_it_breaks():
    """Break 16-20 h while the pump is off: the pipe carries nothing before and after, but
    shut it leaves the pump's discharge node without its water (its head falls away from the
    network's), and the detector sees that within two steps, and the repair too. (Before:
    never seen: every flow is the normal state's.)"""
    watch, predicted, _, net = _run(16.0, 20.0)
    j = net.link_index("101")
    normal = predicted[frozenset()]
    idle = [abs(normal.flow[normal.at(t), j]) for t, _ in watch.known if 16 * 3600 <= t < 20 * 3600]
    assert max(idle) < 1.0                       # the normal state has it idle too (gpm)
    ch = _changes(watch)
    assert ch[0][1] == ["brk"] and 16.0 <= ch[0][0] <= 16.0 + 2 * DT / 3600
    assert ch[1][1] == [] and 20.0 <= ch[1][0] <= 20.0 + 2 * DT / 3600
    assert len(ch) == 2


def test_no_false_alarm_over_48h_with_tank_cycling_and_demand_noise():
    """Fault-free 48 h plant (Net3's three tanks fill and drain, the Lake pump switches every
    day) whose demands are off by +-10 %, redrawn hourly: the flows are far from the normal
    prediction (residual > 1), yet the candidate break is never declared — its pipe either
    carries water or its ends read one head. (Before: declared at 0, 17 and 47 h, whenever
    the pump was off and the drifted break state fitted the noisy flows better.)"""
    watch, *_ = _run(20.0, 24.0, hours=48.0, plant_faults=False, demand=0.1)
    assert len(watch.known) == 48 * 12
    assert max(r for _, r in watch.detector.residuals) > 1.0
    assert not any(s for _, s in watch.known)


@pytest.mark.parametrize("max_level", [35.2, 35.4])
def test_a_tank_pipe_closed_by_its_full_tank_is_no_break(tmp_path, max_level):
    """Pipe 20 joins tank 3 to the network; EPANET closes it while the tank is full. With tank
    3's top lowered to ``max_level`` (35.5 ft in Net3) and demands off by +-10 %, the plant's
    tank fills at about 32.5 h: the pipe then reads no flow with its ends apart, as broken,
    but the tank's head is at its full level, so no break is declared — whether the normal
    prediction fills it too (35.2 ft, a few hours apart) or never (35.4 ft). A break of the
    pipe is still seen at once and its repair too. (Before: declared while the tank was full.)"""
    text = (SCENARIOS.parent / "inp" / "Net3.inp").read_text()
    inp = tmp_path / "Net3_tank3.inp"
    inp.write_text(re.sub(r"(\n 3\s+129\.0\s+29\.0\s+4\.0\s+)35\.5", rf"\g<1>{max_level}", text))
    watch, _, _, net = _run(20.0, 24.0, hours=48.0, plant_faults=False, demand=0.1,
                            link="20", inp=inp)
    j = net.link_index("20")
    assert any(abs(q[j]) < 1e-3 for _, q, _ in watch.read)      # the full tank closed it
    assert not any(s for _, s in watch.known)
    broken, *_ = _run(20.0, 24.0, hours=48.0, link="20", inp=inp)
    assert _changes(broken) == [(20.0, ["brk"]), (24.0, [])]


@pytest.mark.parametrize("window", [(10.0, 16.0)])
def test_replaying_hydraulics_reads_what_the_loop_measures(window):
    """The premise of ``bench_faults.py --detection``: EPANET's hydraulics with the fault
    switched at its times give, at each control step, the flows and heads the closed loop's
    plant measures (no booster changes them)."""
    watch, _, sc, net = _run(*window)
    rec = simulate_hydraulics(net.path, list(sc.faults), duration_s=sc.time.duration,
                              control_step_s=DT, scenario=sc, network=net)
    for t, flow, head in watch.read:
        i = rec.at(t)
        np.testing.assert_allclose(flow, rec.flow[i], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(head, rec.head[i], rtol=1e-6, atol=1e-6)


def test_a_link_carrying_no_water_scores_its_noise_against_the_network_flow():
    """A dead-end link (mean flow ~0) reading 0.002 gpm of solver noise is not a residual of
    2 (the noise over its own near-zero mean; BWSN-1's dead links scored 1.4 that way and
    pushed a break's detection 20 min late): its scale is floored at 1 % of the network's
    median link flow."""
    import dataclasses
    from dwqc_cli.control.supervisor import FLOW_FLOOR, ResidualDetector

    net = read_network(SCENARIOS.parent / "inp" / "Net3.inp")
    rec = simulate_hydraulics(net.path, [], duration_s=86400.0, control_step_s=DT, network=net)
    flow = rec.flow.copy()
    flow[:, 0] = 0.0                                     # link 0 as a dead end
    normal = dataclasses.replace(rec, flow=flow)
    det = ResidualDetector({frozenset(): normal}, threshold=0.05)
    q = flow[rec.at(36000.0)].copy()
    q[0] = 0.002
    det.update(36000.0, type("M", (), {"flow": q})())
    floor = FLOW_FLOOR * float(np.median(np.abs(flow).mean(axis=0)))
    assert det.residuals[-1][1] == pytest.approx(0.002 / floor)
    assert det.residuals[-1][1] < 0.05


class _Rec:
    """The parts of a HydraulicRecord the detector reads (hourly rows)."""

    def __init__(self, flow, head):
        self.flow, self.head = np.asarray(flow, float), np.asarray(head, float)
        self.status = np.ones_like(self.flow)
        self.times = np.arange(self.flow.shape[0]) * 3600.0

    def at(self, t):
        return int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0,
                           len(self.times) - 1))


def test_repair_of_a_main_left_idle_is_seen_when_its_ends_meet_again():
    """A main (link 0 between nodes 0 and 1) carries 4000 flow units with 8 ft of headloss
    in the normal state; the break state has it shut, its ends 0.004 ft apart (the two parts
    it joins sit at almost the same head). After the repair the plant's main carries
    nothing (the network around it changed during the break) and its ends meet to 1e-12 ft:
    an open idle pipe, the repair. The allowance at the flow counted as none (5 % of 4000
    through this pipe: 0.8 ft of headloss) dwarfs 0.004 ft; judged at the flow read, the
    break state's ends are apart. (Before: the break stayed declared to the run's end, as on
    ky5 after a 4 h break of its main.) One reading of a broken pipe's sides within 1e-6 ft is
    not a repair: the ends must meet ``MEET_STEPS`` readings in a row."""
    T = 48
    q = np.linspace(3000.0, 5000.0, T)
    normal = _Rec(np.c_[q, np.full(T, 50.0)], np.c_[100 + 0.002 * q, np.full(T, 100.0)])
    broken = _Rec(np.c_[np.zeros(T), np.full(T, 50.0)], np.c_[np.full(T, 100.004),
                                                              np.full(T, 100.0)])
    det = residual_detector_of({frozenset(): normal, frozenset({"brk"}): broken})

    class M:
        def __init__(self, flow, head):
            self.flow, self.head = np.array(flow), np.array(head)

    assert det.update(10 * 3600.0, M([4000.0, 50.0], [108.0, 100.0])) == frozenset()
    assert det.update(11 * 3600.0, M([0.0, 50.0], [100.03, 100.0])) == {"brk"}   # shut
    assert det.update(12 * 3600.0, M([0.0, 50.0], [100.03, 100.0])) == {"brk"}
    # still broken, its two sides reading within 1e-6 ft once (both at one level): kept
    assert det.update(13 * 3600.0, M([0.0, 50.0], [100.0 + 5e-7, 100.0])) == {"brk"}
    assert det.update(14 * 3600.0, M([0.0, 50.0], [100.02, 100.0])) == {"brk"}
    # repaired, idle: the ends meet two readings in a row (MEET_STEPS)
    assert det.update(15 * 3600.0, M([1e-5, 50.0], [100.0 + 1e-12, 100.0])) == {"brk"}
    assert det.update(16 * 3600.0, M([1e-5, 50.0], [100.0 + 1e-12, 100.0])) == frozenset()


def residual_detector_of(predicted):
    from dwqc_cli.control.supervisor import ResidualDetector
    return ResidualDetector(predicted, closed={"brk": 0}, ends={"brk": (0, 1)})


def test_a_fault_the_residual_detector_never_saw_is_said():
    """A declared plant fault that no operational-state assessment named while it was on
    (Net2's pipe 1, which carries no water from 18 to 22 h: its break changes no flow) gets a
    warning naming it, its start and the detector's threshold; a detected one, a sensor fault
    and oracle detection get none."""
    from types import SimpleNamespace as NS

    from dwqc_cli.results.story import undetected_faults
    sc = NS(controller=NS(fault_detection=NS(mode="residual", threshold=0.05)),
            faults=[NS(id="b1", type="pipe_break"), NS(id="b2", type="pipe_break"),
                    NS(id="s", type="sensor_fault")])
    kpis = {"fault_events": [{"fault": f, "event": ev, "time_h": h} for f, ev, h in
                             (("b1", "on", 18.0), ("b1", "off", 22.0), ("b2", "on", 5.5),
                              ("s", "on", 3.0))],
            "operational_state_events": [{"faults": ["b2"], "time_h": 5.6}]}
    got = undetected_faults(kpis, sc)
    assert len(got) == 1 and got[0].startswith("fault b1 (on at 18:00) was never detected")
    assert "threshold (0.05)" in got[0]
    assert undetected_faults({**kpis, "operational_state_events": [
        {"faults": ["b2"], "time_h": 5.6}, {"faults": ["b1", "b2"], "time_h": 18.1}]}, sc) == []
    oracle = NS(controller=NS(fault_detection=NS(mode="oracle", threshold=0.05)),
                faults=sc.faults)
    assert undetected_faults(kpis, oracle) == []
    assert undetected_faults({"fault_events": kpis["fault_events"]}, sc) == []
    # a false alarm naming b1 at 05:00, hours before it came, is no detection of it
    alarm = {**kpis, "operational_state_events": [{"faults": ["b1"], "time_h": 5.0},
                                                   {"faults": [], "time_h": 5.5},
                                                   {"faults": ["b2"], "time_h": 5.6}]}
    assert [w.split(" (")[0] for w in undetected_faults(alarm, sc)] == ["fault b1"]
