"""Issue 17 against EPANET: the clairvoyant yardstick (its schedule replayed reproduces its own
prediction where superposition holds; SETPOINT boosters kept active; gap_to_clairvoyant in
kpis.json), the economic RFMPC objective (less chlorine than tracking, band held) and the
IJCAI-25 challenge metrics (by hand on a tiny table)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from dwqc_cli import api
from dwqc_cli.planning.clairvoyant import clairvoyant_schedule
from dwqc_cli.pipeline import load_checked
from dwqc_cli.plant.responses import forget_runs, run_schedule
from dwqc_cli.results.kpis import challenge_metrics

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "normal_base.yaml"
BOOSTERS = ["2", "5", "8", "10", "14", "20", "25", "24"]


def _write(tmp_path: Path, body: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(body).format(base=BASE, normal=ROOT / "scenarios" / "normal.yaml"))
    return p


def test_challenge_metrics_by_hand():
    # two nodes, band [0.2, 0.4]; three steps
    y = np.array([[0.30, 0.10],     # node 2 below by 0.1
                  [0.45, 0.30],     # node 1 above by 0.05
                  [0.30, 0.30]])
    lo, hi = np.array([0.2, 0.2]), np.array([0.4, 0.4])
    u = np.array([[0.5, 1.0], [0.7, 1.0], [0.6, 2.0]])   # two boosters, three steps
    m = challenge_metrics(y, lo, hi, u, injected_kg=1.25)
    assert m["cost_injection_sum"] == pytest.approx(5.8)
    assert m["cost_chlorine_kg"] == 1.25
    # booster 1: |0.2| + |-0.1| -> mean 0.15; booster 2: 0 + 1 -> 0.5: max 0.5
    assert m["smoothness_mg_L_per_step"] == pytest.approx(0.5)
    # violations 0.1 + 0.05 over 6 node-steps
    assert m["bound_violation_mg_L"] == pytest.approx(0.15 / 6)
    # per node means 0.05/3 and 0.1/3
    assert m["fairness_mg_L"] == pytest.approx(0.05 / 3)
    assert set(m["units"]) >= {"cost_injection_sum", "bound_violation_mg_L", "fairness_mg_L"}


FLOWPACED = """
extends: {base}
name: fp
time: {{duration: 5h}}
evaluation: {{start: 2h, end: 5h}}
boosters: [{boosters}]
# superposition holds: the tanks' fixed SETPOINT sources off, EPANET's quality tolerance fine
quality:
  tolerance: 1.0e-4
  sources: [{{node: 17, type: MASS, value: 0}}, {{node: 18, type: MASS, value: 0}}]
controller: {{type: clairvoyant}}
"""


@pytest.fixture(scope="module")
def flowpaced(tmp_path_factory):
    d = tmp_path_factory.mktemp("clairvoyant_fp")
    bs = ", ".join(f"{{{{node: {b}, type: FLOWPACED, u_min: 0, u_max: 0.5, initial: 0.1}}}}"
                   for b in BOOSTERS)
    f = _write(d, FLOWPACED.replace("{boosters}", bs))
    loaded, net = load_checked(f)
    return loaded.scenario, net, clairvoyant_schedule(loaded.scenario, net)


def test_clairvoyant_replay_reproduces_its_prediction_on_flowpaced_boosters(flowpaced):
    sc, net, r = flowpaced
    assert r.responses.G.shape[2] == 8 * 5          # hourly moves over 5 h
    assert r.replay_rmse() <= 0.005                  # identification target
    assert r.replay_rmse() < 1e-3                    # superposition: exact up to the tolerance
    assert r.violation_mg_L == pytest.approx(0.0, abs=1e-9)
    assert r.in_band_fraction == 1.0
    # the replay is the plant itself: the same schedule through run_schedule gives the same
    forget_runs()                    # a fresh EPANET run, not the kept one
    again = run_schedule(sc, net, r.schedule)
    assert np.allclose(again.chlorine, r.replayed)
    assert r.replayed_kg == pytest.approx(r.predicted_kg, rel=1e-3)


def test_reachable_range_bounds_every_schedule(flowpaced):
    sc, net, r = flowpaced
    y_min, y_max = r.reachable()
    assert (y_min <= r.predicted + 1e-9).all() and (r.predicted <= y_max + 1e-9).all()
    # the extreme schedules are the bounds (every gain of a FLOWPACED dose is >= 0)
    top = run_schedule(sc, net, np.full((1, 8), 0.5))
    bottom = run_schedule(sc, net, np.zeros((1, 8)))
    assert np.abs(top.chlorine - y_max).max() < 1e-3
    assert np.abs(bottom.chlorine - y_min).max() < 1e-3
    assert r.holdable()[r.in_window].all()


def test_clairvoyant_spends_no_more_chlorine_than_constant_dosing(flowpaced):
    sc, net, r = flowpaced
    # least chlorine among schedules in band: a constant schedule in band costs more (0.05
    # mg/L everywhere holds this plant's band, 1.18 kg against about 0.44)
    held = 0
    for level in (0.05, 0.1):
        run = run_schedule(sc, net, np.full((1, 8), level))
        y = run.chlorine[r.in_window]
        if ((y >= r.lo) & (y <= r.hi)).all():
            held += 1
            assert run.mass_kg.sum() >= r.replayed_kg - 1e-6
    assert held >= 1


SETPOINT = """
extends: {base}
name: sp
time: {{duration: 6h}}
evaluation: {{start: 3h, end: 6h}}
controller: {{type: clairvoyant}}
"""


def test_clairvoyant_on_setpoint_boosters_holds_the_band_in_the_replay(tmp_path):
    loaded, net = load_checked(_write(tmp_path, SETPOINT))
    r = clairvoyant_schedule(loaded.scenario, net)
    assert r.in_band_fraction >= 0.99
    # the replay is the truth: its chlorine and mass are what the closed loop of the same
    # schedule shows
    forget_runs()                    # a fresh EPANET run, not the kept one
    again = run_schedule(loaded.scenario, net, r.schedule)
    assert np.allclose(again.chlorine, r.replayed) and again.mass_kg.sum() == r.replayed_kg
    # one LP without learning (replay_rounds=0) is the round the learned rounds start from:
    # the kept round is at least as good
    once = clairvoyant_schedule(loaded.scenario, net, replay_rounds=0,
                                responses=r.responses)
    assert once.iterations == 1 and r.in_band_fraction >= once.in_band_fraction


def test_gap_to_clairvoyant_in_kpis(tmp_path):
    f = _write(tmp_path, SETPOINT.replace("{{type: clairvoyant}}", "{{type: constant}}"))
    res = api.run(f, baseline=False, compare_clairvoyant=True)
    gap = res.kpis["gap_to_clairvoyant"]
    assert gap["in_band_fraction"] == res.kpis["in_band_fraction_overall"]
    assert gap["clairvoyant_in_band_fraction"] >= gap["in_band_fraction"]
    assert gap["gap"] == pytest.approx(gap["clairvoyant_in_band_fraction"]
                                       - gap["in_band_fraction"])
    assert gap["clairvoyant_chlorine_kg"] < res.kpis["chlorine_injected_kg"]
    assert "challenge_metrics" in res.kpis
    # SETPOINT boosters: the yardstick says it is an approximation, not an upper bound
    assert gap["upper_bound"] is False and "not an upper bound" in gap["note"]


SHORT = """
extends: {normal}
name: short_{objective}
time: {{duration: 3h, control_step: 5 min}}
evaluation: {{start: 1h, end: 3h}}
controller:
  type: rfmpc
  mode: decentralized
  objective: {objective}
  prediction_horizon: 2h
  control_horizon: 2h
  move_blocking: 6
  feasibility_every: 0
"""


def test_economic_objective_injects_less_than_tracking(tmp_path):
    kp = {}
    for obj in ("tracking", "economic"):
        body = SHORT.replace("{objective}", obj)
        kp[obj] = api.run(_write(tmp_path, body, f"{obj}.yaml"), baseline=False).kpis
    assert kp["economic"]["chlorine_injected_kg"] < 0.97 * kp["tracking"]["chlorine_injected_kg"]
    assert kp["economic"]["in_band_fraction_overall"] >= 0.97
    # economic residuals sit lower in the band than tracking's (midpoint reference)
    mean = {o: np.mean([v["mean"] for v in k["chlorine_mg_L"].values()]) for o, k in kp.items()}
    assert mean["economic"] < mean["tracking"]


BREAK = """
extends: {normal}
name: break_{objective}
time: {{duration: 4h, control_step: 5 min}}
evaluation: {{start: 1h, end: 4h}}
faults:
  - {{id: pipe17, type: pipe_break, link: 17, start: "1:30", end: "2:30"}}
controller:
  type: rfmpc
  mode: distributed
  objective: {objective}
  prediction_horizon: 2h
  control_horizon: 2h
  move_blocking: 6
  feasibility_every: 0
  switching: {{mode: soft, steps: 2, hold_steps: 1}}
  fault_detection: {{mode: oracle, delay_steps: 1}}
"""


def test_economic_objective_through_a_break_with_soft_switching(tmp_path):
    kp = {}
    for obj in ("tracking", "economic"):
        body = BREAK.replace("{objective}", obj)
        kp[obj] = api.run(_write(tmp_path, body, f"b_{obj}.yaml"), baseline=False).kpis
    assert kp["economic"]["chlorine_injected_kg"] < kp["tracking"]["chlorine_injected_kg"]
    assert kp["economic"]["in_band_fraction_overall"] >= 0.97
    # the break switched the controllers softly (blend QPs with the economic cost)
    sw = kp["economic"]["switching_events"]
    assert any(e["switching"] == "soft" and e["to"] == "disturbed" for e in sw)
