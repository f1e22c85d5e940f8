"""The joint reach claim checked on the plant (control/plant_reach.py): the node-steps called
within reach are ones a single schedule within the bounds held in band in EPANET, and every
other node-step carries a reason.

Net1 (inp/, generated scenario unchanged) is the case that showed the need: all of booster 10's
water passes SETPOINT booster 11 (u_max 0.5), and the best constant dosing passes 0.86 mg/L
through 11 (its inflow above its set-point) before the pump stops; that water holds the far node
23 in band hours later. The model's joint LP keeps every SETPOINT booster active, so it cannot:
its schedule held 0.24 of the window in EPANET against the constant's 0.44, and node 23 was
called "band unattainable within bounds"."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dwqc_cli import pipeline
from dwqc_cli.planning.replay import CONSTANT, LP, PlantReach
from dwqc_cli.config.bands import window_steps
from dwqc_cli.planning.service import (PART_MIN_STEPS, _plant_records,
                                              serviceability)
from dwqc_cli.plant.responses import forget_runs, run_schedule

ROOT = Path(__file__).resolve().parent.parent
SETUP: dict = {}          # the fixture's controls and horizon


@pytest.fixture(scope="module")
def net1(tmp_path_factory):
    from dwqc_cli import api
    out = tmp_path_factory.mktemp("reach") / "net1.yaml"
    api.scenario_new(ROOT / "inp" / "Net1.inp", 2, 5, out, controller="rfmpc", duration_h=24)
    loaded, net = pipeline.load_checked(out)
    inputs = pipeline.controller_inputs(loaded, net)
    sc = loaded.scenario
    model = inputs.models["normal"]
    horizon = int(round(sc.controller.prediction_horizon / sc.time.control_step))
    model_only = serviceability(sc, model, inputs.normal.controls, horizon)
    shown = serviceability(sc, model, inputs.normal.controls, horizon, network=net)
    SETUP.update(controls=inputs.normal.controls, horizon=horizon)
    return sc, net, model, model_only, shown


def _in_band(sc, y):
    lo = np.array([sc.band_of(n).low for n in sc.monitored_ids])
    hi = np.array([sc.band_of(n).high for n in sc.monitored_ids])
    return (y >= lo - 1e-9) & (y <= hi + 1e-9)


def test_node_steps_within_reach_are_held_by_one_schedule_in_epanet(net1):
    sc, net, model, _, shown = net1
    p = shown.plant
    assert p is not None and p.schedule is not None
    win = window_steps(sc, float(sc.time.control_step), shown.attainable.shape[0])
    forget_runs()                                        # (not the run kept from the check)
    run = run_schedule(sc, net, p.schedule)              # replayed independently
    inside = _in_band(sc, run.chlorine)
    assert (shown.attainable[win] == inside[win]).all()
    # the mask is that schedule's: as many node-steps as the best candidate held
    assert int(shown.attainable[win].sum()) == max(p.counts.values())


def test_best_joint_schedule_shown_is_not_worse_than_constant_dosing(net1):
    """The model's LP (SETPOINT boosters kept active) holds fewer node-steps in EPANET than the
    boosters at their best constant: the set shown is the best of the constant's and the
    corrected LP's (never fewer than the constant's), and no node the constant holds for
    much of the window is called out of reach within bounds."""
    sc, net, _, model_only, shown = net1
    p = shown.plant
    win = window_steps(sc, float(sc.time.control_step), shown.attainable.shape[0])
    const = run_schedule(sc, net, np.array([[b.initial for b in sc.boosters]]))
    const_held = int(_in_band(sc, const.chlorine)[win].sum())
    assert int(shown.attainable[win].sum()) >= const_held
    assert p.counts[CONSTANT] == const_held and p.counts[CONSTANT] > p.counts[LP]
    assert p.counts[p.chosen] == max(p.counts.values()) >= p.counts[CONSTANT]
    # a node the constant holds for much of the window is never called out of reach
    held = _in_band(sc, const.chlorine)
    for j, n in enumerate(sc.monitored_ids):
        if held[win, j].mean() > 0.4:
            assert all(r["reason"] != "band unattainable within bounds"
                       for r in shown.records if r["node"] == n), n


def test_every_node_step_outside_the_mask_has_a_reason(net1):
    sc, _, _, _, shown = net1
    dt = float(sc.time.control_step)
    win = window_steps(sc, dt, shown.attainable.shape[0])
    for j, n in enumerate(sc.monitored_ids):
        off = ~shown.attainable[win, j]
        recs = [r for r in shown.records if r["node"] == n]
        if off.sum() >= PART_MIN_STEPS:
            assert recs, n
        whole = any("hours" not in r for r in recs)    # within bounds / unreachable: the window
        named = np.zeros(win.size, dtype=bool)
        for r in recs:
            for a, b in r.get("hours", []):
                at = (win * dt >= a * 3600 - 1e-6) & (win * dt < b * 3600 - 1e-6)
                assert not (at & ~off).any(), (n, r["reason"])   # never a held node-step
                named |= at
        if not whole:
            assert (off & ~named).sum() < PART_MIN_STEPS * len(recs or [1]), n
    assert all(r["detail"] for r in shown.records)


def test_plant_records_name_model_misses_and_trade_offs():
    """A claimed node-step the LP's own replay misses is 'band not shown reachable' with the
    model's error; one the LP's replay holds but the chosen schedule does not is 'jointly'."""
    from types import SimpleNamespace
    sc = SimpleNamespace(monitored_ids=["a", "b"])
    n, win = 20, np.arange(10, 20)
    claimed = np.zeros((n, 2), dtype=bool)
    claimed[10:16, 0] = True                  # a: claimed 10..15, the LP's replay misses them
    claimed[12:18, 1] = True                  # b: claimed 12..17, the LP's replay holds them
    lp_held = np.ones((n, 2), dtype=bool)
    lp_held[10:16, 0] = False
    err = np.zeros((n, 2))
    err[10:16, 0] = -0.05
    p = PlantReach(held=np.ones((n, 2), dtype=bool), chosen=CONSTANT, lp_held=lp_held,
                   lp_error=err, lp_claims=claimed, counts={LP: 12, CONSTANT: 15},
                   inactive={"11": 7})
    got = {r["node"]: r for r in _plant_records(sc, claimed, p, win, 300.0)}
    assert got["a"]["reason"] == "band not shown reachable"
    assert got["a"]["model_error_mg_L"] == pytest.approx(0.05)
    assert "0.050 mg/L" in got["a"]["detail"] and "11 at 7 control steps" in got["a"]["detail"]
    assert got["b"]["reason"] == "band unattainable jointly"
    assert "12 node-steps" in got["b"]["detail"] and "15" in got["b"]["detail"]
    assert got["a"]["hours"] == [pytest.approx([10 * 300 / 3600, 16 * 300 / 3600])]
    assert "faults" not in got["a"] and "fault(s)" not in got["a"]["detail"]
    # a fault acting before the missed hours (not a sensor fault, not one starting after them)
    # is named: the LP's model is the normal state's
    F = SimpleNamespace
    sc.faults = [F(id="f1", type="pipe_break", link="9", start=3000.0, end=4000.0),
                 F(id="s1", type="sensor_fault", node="a", start=0.0, end=None),
                 F(id="late", type="pump_failure", link="7", start=6000.0, end=None)]
    got = {r["node"]: r for r in _plant_records(sc, claimed, p, win, 300.0)}
    assert got["a"]["faults"] == ["f1"]
    assert "fault(s) f1 (pipe_break on 9, 00:50-01:06)" in got["a"]["detail"]


def test_a_run_reports_which_joint_schedule_it_was_judged_on(tmp_path):
    k = pipeline.run(_short_net1(tmp_path)).kpis
    assert k["joint_reach_on_plant"]["best_joint_schedule"]
    assert set(k["joint_reach_on_plant"]["node_steps_held_in_window"]) >= {LP, CONSTANT}


def _short_net1(tmp_path):
    from dwqc_cli import api
    out = tmp_path / "short.yaml"
    api.scenario_new(ROOT / "inp" / "Net1.inp", 2, 5, out, controller="rfmpc", duration_h=14)
    return out


def test_a_plant_that_fails_leaves_the_models_claim_and_says_so(net1, monkeypatch):
    from dwqc_cli.planning import replay as pr
    from dwqc_cli.errors import PlantError
    sc, net, model, model_only, _ = net1

    def boom(*a, **k):
        raise PlantError("the hydraulics stopped at 18.5 h")
    monkeypatch.setattr(pr, "plant_reach", boom)
    got = serviceability(sc, model, SETUP["controls"], SETUP["horizon"], network=net)
    assert got.plant is None and "not checked on the plant" in got.plant_note
    assert "18.5 h" in got.plant_note
    assert (got.attainable == model_only.attainable).all()


def test_the_plant_check_is_cached_and_read_back(net1, tmp_path):
    from dwqc_cli.planning import replay as pr
    sc, net, model, _, shown = net1
    first = pr.plant_reach(sc, net, model, shown.joint, cache_dir=tmp_path)
    assert len(list(tmp_path.iterdir())) == 1
    calls = []
    real = pr._plant_reach
    pr._plant_reach = lambda *a: calls.append(1) or real(*a)
    try:
        again = pr.plant_reach(sc, net, model, shown.joint, cache_dir=tmp_path)
    finally:
        pr._plant_reach = real
    assert not calls
    assert again.chosen == first.chosen and again.counts == first.counts
    assert again.inactive == first.inactive
    for f in ("held", "lp_held", "lp_error", "lp_claims", "schedule"):
        assert np.array_equal(getattr(again, f), getattr(first, f)), f
    # with a declared fault: its own entry, its counts under the fault read back
    from dwqc_cli.config.models import PipeBreak
    brk = (PipeBreak(id="b", type="pipe_break", link="10", start=36000.0, end=50400.0),)
    faulted = pr.plant_reach(sc, net, model, shown.joint, cache_dir=tmp_path, faults=brk)
    assert len(list(tmp_path.iterdir())) == 2 and faulted.fault_counts
    back = pr.plant_reach(sc, net, model, shown.joint, cache_dir=tmp_path, faults=brk)
    assert back.fault_counts == faulted.fault_counts and back.chosen == faulted.chosen
    assert len(list(tmp_path.iterdir())) == 2


def test_the_plans_lp_keeps_room_inside_the_band_without_more_violations(tmp_path):
    """The corrected LP (the feedforward plan's) prices coming within INNER_SHARE of the band's
    edges below any violation: on Net3 (generated 4/10) the violations it reports are the
    plain LP's, and many more node-steps of its predicted schedule keep that room (measured:
    0.60 -> 0.92 of the window) — a plan on the edges is pushed out by any unseen disturbance."""
    from dwqc_cli import api
    from dwqc_cli.planning.lp import REWEIGHT, TOL_MG_L, _joint_reach
    from dwqc_cli.planning.replay import INNER_SHARE
    out = tmp_path / "net3.yaml"
    api.scenario_new(ROOT / "inp" / "Net3.inp", 4, 10, out, controller="rfmpc", duration_h=24)
    loaded, net = pipeline.load_checked(out)
    sc = loaded.scenario
    model = pipeline.controller_inputs(loaded, net).models["normal"]
    mon = sc.monitored_ids
    rows = [model.nodes.index(n) for n in mon]
    lo = np.array([sc.band_of(n).low for n in mon])
    hi = np.array([sc.band_of(n).high for n in mon])
    d = INNER_SHARE * (hi - lo)
    win = window_steps(sc, float(model.control_step_s), model.n_steps)
    got = {}
    for label, inner in (("plain", None), ("inner", dict(zip(mon, d.tolist())))):
        j = _joint_reach(sc, model, TOL_MG_L, REWEIGHT, inner=inner)
        assert j.solved
        y = model.simulate(j.schedule)[:, rows]
        w = win[win < y.shape[0]]
        got[label] = (int((~j.ok[w]).sum()), float(j.violation[w].sum()),
                      float(((y[w] >= lo + d - 1e-6) & (y[w] <= hi - d + 1e-6)).mean()))
    (n0, v0, r0), (n1, v1, r1) = got["plain"], got["inner"]
    assert n1 <= n0 and v1 <= v0 * 1.01 + 1e-6       # no more violations bought for room
    assert r1 >= r0 + 0.1


def test_out_of_band_spans_never_run_past_the_window():
    """kpis.json ``unserved_nodes[].hours``: a span still on at the window's last sample ends
    there (the run's end), not a control step after it (a 24 h run printed 24.17 h)."""
    import numpy as np

    from dwqc_cli.planning.service import _spans
    steps = np.arange(72, 145)                    # 12:00-24:00 at 10 min
    mask = np.zeros(steps.size, bool)
    mask[10:20] = True                            # 13:40-15:20
    mask[-4:] = True                              # 23:30 to the end
    got = _spans(mask, steps, 600.0)
    assert np.allclose(got, [[13 + 40 / 60, 15 + 20 / 60], [23.5, 24.0]])


def _held_under(sc, net, schedule, link, start_h, hours, n):
    """Node-steps of the window (of ``n`` steps, the reach mask's) in band with ``schedule``
    played under a break of ``link`` from ``start_h`` for ``hours``."""
    from dwqc_cli.config.models import PipeBreak
    f = PipeBreak(id="b", type="pipe_break", link=link, start=start_h * 3600.0,
                  end=(start_h + hours) * 3600.0)
    faulted = sc.model_copy(update={"faults": [f]})
    win = window_steps(sc, float(sc.time.control_step), n)
    inside = _in_band(sc, run_schedule(faulted, net, schedule).chlorine)
    return int(inside[win].sum())


def test_each_candidate_is_also_judged_under_the_declared_faults_whenever_they_come(net1):
    """A declared break is replayed every FAULT_EVERY_S of the window whatever its declared
    start; each candidate's count there is what EPANET holds under the worst of those breaks;
    the plan is the candidate with the most node-steps fault-free plus that; without faults
    nothing changes."""
    from dwqc_cli.config.models import PipeBreak
    from dwqc_cli.planning import replay as pr
    from dwqc_cli.planning.faults import FAULT_EVERY_S
    sc, net, model, _, shown = net1
    dt = float(sc.time.control_step)
    n = shown.attainable.shape[0]
    win = window_steps(sc, dt, n)
    got = {}
    for start in (10.0, 15.5):             # the declared start is not the plan's to know
        f = PipeBreak(id="b", type="pipe_break", link="10", start=start * 3600.0,
                      end=(start + 4.0) * 3600.0)
        got[start] = pr.plant_reach(sc, net, model, shown.joint, faults=(f,))
    a, b = got[10.0], got[15.5]
    assert a.fault_counts == b.fault_counts and a.chosen == b.chosen
    assert set(a.fault_counts) == set(a.counts)
    w0, w1 = win[0] * dt / 3600.0, (win[-1] + 1) * dt / 3600.0
    starts = np.arange(w0, w1 - 4.0 + 1e-6, FAULT_EVERY_S / 3600.0)
    assert starts.size >= 2
    from dwqc_cli.planning.values import initial_values
    for name, U in ((a.chosen, a.schedule), (CONSTANT, initial_values(sc, net)[None, :])):
        worst = min(_held_under(sc, net, U, "10", s, 4.0, n) for s in starts)
        assert a.fault_counts[name] == pytest.approx(worst), name
    score = {k: a.counts[k] + a.fault_counts[k] for k in a.counts}
    assert score[a.chosen] == max(score.values())
    assert a.summary()["node_steps_held_under_declared_faults"][a.chosen] == \
        pytest.approx(a.fault_counts[a.chosen], abs=0.05)
    plain = pr.plant_reach(sc, net, model, shown.joint)
    assert plain.fault_counts == {} and plain.chosen == shown.plant.chosen
    assert "node_steps_held_under_declared_faults" not in plain.summary()


def test_a_fault_replay_epanet_cannot_run_is_left_out_not_the_plan(net1, monkeypatch):
    """A declared fault that does not balance at one of its replayed starts costs that replay,
    for every candidate alike, never the plant check."""
    from dwqc_cli.config.models import PipeBreak
    from dwqc_cli.errors import PlantError
    from dwqc_cli.plant import responses
    from dwqc_cli.planning import replay as pr
    sc, net, model, _, shown = net1
    f = PipeBreak(id="b", type="pipe_break", link="10", start=36000.0, end=50400.0)
    whole = pr.plant_reach(sc, net, model, shown.joint, faults=(f,))
    real = responses.run_schedule

    def unbalanced_at_noon(scenario, network, U, nodes=None, full=False):
        if any(g.id == "b" and g.start == 12 * 3600.0 for g in scenario.faults):
            raise PlantError("EPANET cannot balance the hydraulics at 12:00")
        return real(scenario, network, U, nodes, full)
    monkeypatch.setattr(responses, "run_schedule", unbalanced_at_noon)
    responses.forget_runs()
    got = pr.plant_reach(sc, net, model, shown.joint, faults=(f,))
    assert got is not None and set(got.fault_counts) == set(whole.fault_counts)
    assert got.counts == whole.counts
    # the worst is over the later starts only
    from dwqc_cli.planning.faults import FAULT_EVERY_S
    later = np.arange(12.0, 20.0 + 1e-6, FAULT_EVERY_S / 3600.0)[1:]
    held = [_held_under(sc, net, got.schedule, "10", s, 4.0, shown.attainable.shape[0])
            for s in later]
    assert got.fault_counts[got.chosen] == pytest.approx(min(held))
