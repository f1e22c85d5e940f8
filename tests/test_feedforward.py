"""The feedforward plan (``controller.feedforward: plant_schedule``): the MPC anchored at the
best joint schedule shown on the nominal plant and tracking that schedule's EPANET response.

On the zone QP (synthetic model, plant = model): with a plan whose response lies inside the
tightened band, the closed loop reproduces the plan; without it the same loop goes to the band
midpoint. On the pipeline (Net1, generated scenario): the plan is the nominal plant's (the same
whatever the uncertainty seed), its stored response is what EPANET does with it, and the run
says which plan it followed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dwqc_cli import pipeline
from dwqc_cli.control import needs
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSettings
from dwqc_cli.plant import responses
from dwqc_cli.plant.responses import run_schedule
from synthetic import synthetic_model

ROOT = Path(__file__).resolve().parent.parent


def _plan(m, K):
    """A smooth time-varying schedule inside the bounds, and the model's response to it."""
    k = np.arange(K)[:, None]
    u = 0.32 + 0.05 * np.sin(2 * np.pi * k / 96 + np.arange(m.n_inputs)[None, :])
    return u, m.simulate(u)


def _closed_loop(m, qp, u_plan, k_start, steps):
    u_hist = u_plan[:k_start].copy()
    ys = []
    for k0 in range(k_start, k_start + steps):
        sol = qp.solve(k0, u_hist, bias=np.zeros(qp.Nz))
        u = u_hist[-1].copy()
        u[qp.bz] = sol.u_now
        u_hist = np.vstack([u_hist, u])
        ys.append(m.simulate(u_hist)[k0 + 1][qp.nz])
    return np.array(ys), u_hist


def test_zone_qp_follows_a_feasible_plan_and_its_reference():
    m = synthetic_model(3, 3, n_steps=500, seed=4)
    u_plan, y_plan = _plan(m, 400)
    base = dict(horizon=72, control_horizon=72, move_blocking=6, head_blocking=1, head_steps=6,
                band_lo=np.full(3, 0.1), band_hi=np.full(3, 0.6), safety_zone=np.full(3, 0.02),
                du_weight=0.01, u_weight=2.0, u_nominal=np.full(3, 0.3),
                solver={"eps_abs": 1e-6, "eps_rel": 1e-6})
    z = Zone("z", tuple(m.boosters), tuple(m.nodes))
    with_plan = ZoneQP(m, z, ZoneSettings(**base, u_plan=u_plan, ref_plan=y_plan))
    ys, us = _closed_loop(m, with_plan, u_plan, 60, 60)
    assert np.abs(us[60:] - u_plan[60:120]).max() < 0.01
    assert np.abs(ys - y_plan[61:121]).max() < 0.01
    # the same loop without the plan settles elsewhere: the plan is what it followed
    plain = ZoneQP(m, z, ZoneSettings(**base))
    ys0, us0 = _closed_loop(m, plain, u_plan, 60, 60)
    assert np.abs(us0[60:] - u_plan[60:120]).max() > 0.03


def test_plan_at_is_the_plans_mean_over_each_move_block_and_holds_past_its_end():
    m = synthetic_model(2, 2, n_steps=300, seed=1)
    K = 100
    u_plan = np.tile(np.arange(K, dtype=float)[:, None], (1, 2)) / 1000.0
    ref = np.tile(np.arange(K + 1, dtype=float)[:, None], (1, 2)) / 1000.0 + 0.25
    qp = ZoneQP(m, Zone("z", tuple(m.boosters), tuple(m.nodes)),
                ZoneSettings(horizon=24, control_horizon=24, move_blocking=6, head_blocking=1,
                             head_steps=3, u_plan=u_plan, ref_plan=ref, u_weight=1.0))
    r, un = qp.plan_at(10)
    assert np.allclose(r[:, 0], (np.arange(11, 35)) / 1000.0 + 0.25)
    starts = qp.bstart.tolist()                        # [0, 1, 2, 3, 9, 15, 21]
    ends = starts[1:] + [24]
    want = [np.mean(np.arange(10 + s, 10 + e)) / 1000.0 for s, e in zip(starts, ends)]
    assert np.allclose(un[:, 1], want)
    r, un = qp.plan_at(95)                             # over the end: the last row holds
    assert np.allclose(r[-1], ref[-1]) and np.allclose(un[-1], u_plan[-1])
    r, un = qp.plan_at(150)                            # past it: every row is the last
    assert np.allclose(r, ref[-1]) and np.allclose(un, u_plan[-1])


@pytest.fixture(scope="module")
def net1(tmp_path_factory):
    from dwqc_cli import api
    out = tmp_path_factory.mktemp("ff") / "net1.yaml"
    gen = api.scenario_new(ROOT / "inp" / "Net1.inp", 2, 5, out, controller="rfmpc",
                           duration_h=24)
    return out, gen


def test_generated_scenario_plans_ahead_on_the_nominal_plant(net1):
    path, gen = net1
    assert gen.scenario.controller.feedforward == "plant_schedule"
    # a booster a fault cuts off passes no water: it holds (its first water after the repair
    # is dosed; "off" sent it out undosed)
    assert gen.scenario.controller.emergency.strategy == "hold"
    assert "plan" in needs(gen.scenario)
    loaded, net = pipeline.load_checked(path)
    inputs = pipeline.controller_inputs(loaded, net)
    plan = inputs.plan
    assert plan is not None and plan.u.shape[1] == len(loaded.scenario.boosters)
    sc = loaded.scenario
    # its response is what EPANET does with it
    responses.forget_runs()          # a fresh EPANET run, not the kept one
    y = run_schedule(sc, net, plan.u).chlorine
    n = min(len(y), len(plan.y))
    assert np.allclose(y[:n], plan.y[:n], atol=1e-9)
    # made from what is known before the run: the nominal plant, whatever the uncertainty
    # (the models are identified on the nominal plant too: identification.uncertainty false)
    noisy, _ = pipeline.load_checked(path, {"uncertainty.demand": 0.1, "uncertainty.seed": 3})
    other = pipeline.controller_inputs(noisy, net).plan
    assert np.array_equal(other.u, plan.u) and np.array_equal(other.y, plan.y)


def test_a_run_says_which_plan_it_followed_and_holds_what_the_plan_holds(net1):
    from dwqc_cli import api
    path, _ = net1
    res = api.run(path)
    k = res.kpis
    assert k["feedforward"]["plan"] == k["joint_reach_on_plant"]["best_joint_schedule"]
    # the closed loop is judged on the node-steps the plan was shown to hold: it keeps them
    assert k["in_band_fraction_where_attainable"] >= 0.95
    assert k["in_band_fraction_overall"] >= k["constant_dosing"]["in_band_fraction_overall"] - 0.005


def test_fault_states_keep_the_plans_inputs_but_not_its_fault_free_response(net1):
    """Distributed mode: the normal state's QPs follow the plan; a fault state's keep its
    inputs as their anchor (the plan was judged under the declared fault) but track the band's
    reference, not the plan's response (the plan's hydraulics are not theirs), with no plan
    band rows."""
    from dwqc_cli.control import build_controller
    path, _ = net1
    loaded, net = pipeline.load_checked(path, {
        "controller.mode": "distributed",
        "faults": [{"id": "p12", "type": "pipe_break", "link": "12", "start": "14:00",
                    "end": "16:00"}]})
    inputs = pipeline.controller_inputs(loaded, net)
    assert inputs.plan is not None
    ctrl = build_controller(loaded.scenario, net, inputs)
    normal = [q for k, st in ctrl.sets.items() if not k for q in st.qps.values() if q]
    faulty = [q for k, st in ctrl.sets.items() if k for q in st.qps.values() if q]
    assert normal and all(q.s.u_plan is not None for q in normal)
    assert faulty and all(q.s.u_plan is not None and q.s.plan_lo is None for q in faulty)
    assert all(np.allclose(q.s.ref_plan, q.s.reference) for q in faulty)
    assert not all(np.allclose(q.s.ref_plan, q.s.reference) for q in normal)



def _counted_run(path, overrides, monkeypatch):
    """``api.run`` with every EPANET plant opened counted by what opened it, the plan's and
    reach check's disk caches cleared first (identification and partition stay cached)."""
    import inspect
    import shutil

    from dwqc_cli import api
    from dwqc_cli.plant import EpanetPlant
    loaded, net = pipeline.load_checked(path, overrides)
    pipeline.controller_inputs(loaded, net)           # identification and partition cached
    for sub in ("plant_reach", "joint"):
        shutil.rmtree(pipeline.cache_dir(loaded) / sub, ignore_errors=True)
    responses.forget_runs()                           # what the set-up above played, kept
    opened: list[str] = []
    enter = EpanetPlant.__enter__

    def counting(self):
        names = [f.function for f in inspect.stack()[1:12]]
        what = next((w for w in ("run_uncontrolled", "run_constant_dosing",
                                 "held_under_faults", "fault_deficits", "_plant_reach",
                                 "run_closed_loop")
                     if w in names), "other")
        opened.append(what)
        return enter(self)

    monkeypatch.setattr(EpanetPlant, "__enter__", counting)
    responses.PLAYED.clear()
    res = api.run(path, overrides)
    return res, opened, list(responses.PLAYED)


def _leak(start: str, end: str) -> list:
    return [{"id": "leak", "type": "pipe_leak", "link": "12", "start": start, "end": end,
             "coefficient": 0.5}]


@pytest.mark.parametrize("faults, twice", [([], 0), (_leak("12:10", "16:10"), 0),
                                           (_leak("12:00", "16:00"), 1)])
def test_each_plant_run_is_made_once(net1, faults, twice, monkeypatch):
    """Uncontrolled once, constant dosing once (shared with the plan's and the reach check's
    replay of the initial values), each plan replay once, the closed loop once. A declared
    fault starting on the plan's grid of fault replays (:mod:`dwqc_cli.planning.faults`: every
    2 h from the window's start, 12:00 here) has its faulted plant's constant dosing played
    once more: the yardstick's full record cannot be read from the plan's replay of it at the
    monitored nodes."""
    path, _ = net1
    res, opened, played = _counted_run(path, {"faults": faults} if faults else None, monkeypatch)
    assert opened.count("run_closed_loop") == 1
    assert opened.count("run_uncontrolled") == 1
    assert "other" not in opened, opened
    assert len(played) - len(set(played)) == twice, "a schedule was played twice on one plant"
    from dwqc_cli.planning.replay import ROUNDS
    plants = 1 if not faults else 2         # the nominal plant's plan; the faulted plant's check
    # the initial values, then at most ROUNDS LP schedules (a round stops when its LP does not
    # solve), per plant; the yardstick's constant run among them, not besides
    made = opened.count("_plant_reach") + opened.count("run_constant_dosing")
    # (with declared faults one more LP schedule on the nominal plant: the one with room)
    assert plants + 1 <= made <= plants * (ROUNDS + 1) + bool(faults)
    # and the plan's candidates (at most ROUNDS + 2) at most once under each of the declared
    # fault's replays (dwqc_cli.planning.faults), the constant dosing under every one, none
    # without a fault
    from dwqc_cli.config.bands import window_steps
    from dwqc_cli.planning.faults import fault_variants
    sc = pipeline.load_checked(path, {"faults": faults} if faults else None)[0].scenario
    dt = float(sc.time.control_step)
    win = window_steps(sc, dt, int(round(float(sc.time.duration) / dt)) + 1)
    n_var = len(fault_variants(sc.model_copy(update={"faults": []}),
                               [f for f in sc.faults], dt, win))
    assert (n_var > 0) == bool(faults)
    replays = opened.count("held_under_faults") + opened.count("fault_deficits")
    assert n_var <= replays <= (ROUNDS + 2) * n_var
    assert "constant_dosing" in res.kpis and "joint_reach_on_plant" in res.kpis


def test_without_a_joint_schedule_the_plan_is_constant_dosing(net1, monkeypatch):
    """When the joint LP has no schedule, the one schedule shown on the plant is every booster
    at its initial value: it is the plan (its EPANET response the reference) and the
    governor's constant run, instead of no plan and a governor that can only watch."""
    from dwqc_cli.planning.replay import CONSTANT
    from dwqc_cli.planning.values import initial_values
    path, _ = net1
    loaded, net = pipeline.load_checked(path)
    monkeypatch.setattr(pipeline, "serviceability_of", lambda *a, **k: None)
    inputs = pipeline.controller_inputs(loaded, net)
    plan, sc = inputs.plan, loaded.scenario
    assert plan is not None and plan.source == CONSTANT
    assert np.allclose(plan.u, initial_values(sc, net)[None, :])
    assert plan.u.shape == (int(round(sc.time.duration / sc.time.control_step)), len(sc.boosters))
    responses.forget_runs()          # a fresh EPANET run, not the kept one
    y = run_schedule(sc, net, plan.u).chlorine
    assert np.allclose(plan.y, y, atol=1e-9) and plan.y_constant is plan.y
    assert any("the plan is constant dosing" in w for w in inputs.warnings)


def test_a_booster_in_no_agent_plays_the_plan(tmp_path):
    """Generated Net3 (4 boosters / 10 nodes): booster 60 controls no monitored node the model
    sees, so no agent moves it; it plays the plan shown on the plant (which the agents' own
    plan assumes) instead of holding its initial value, whose water returns through the tanks
    beyond the model's memory."""
    from dwqc_cli import api
    from dwqc_cli.control import build_controller
    out = tmp_path / "net3.yaml"
    api.scenario_new(ROOT / "inp" / "Net3.inp", 4, 10, out, controller="rfmpc", duration_h=24)
    loaded, net = pipeline.load_checked(out)
    sc = loaded.scenario
    inputs = pipeline.controller_inputs(loaded, net)
    ctrl = build_controller(sc, net, inputs)
    inner = getattr(ctrl, "inner", ctrl)
    in_agent = {b for a in inner.agents for b in a.zone.boosters}
    free = [i for i, b in enumerate(sc.booster_ids) if b not in in_agent]
    assert free, "the generated Net3 keeps a booster out of every agent"
    res = api.run(out)
    u = np.asarray(res.record.injection)
    plan = np.asarray(inputs.plan.u)
    n = min(len(u), len(plan))
    assert np.allclose(u[:n, free], plan[:n, free], atol=1e-9)
    assert not np.allclose(plan[:n, free], [sc.boosters[i].initial for i in free])


def test_band_rows_admit_the_plans_level_inside_the_safety_zone():
    """A plan shown on the plant whose response enters the safety zone (but not past the
    band) is followed: the band rows admit the plan's own level at those steps, and the
    tracking reference is the plan's response, not that response clipped to the tightened
    band (a generated Battle of the Calibration Networks run lowered two boosters below the
    plan for their near nodes' safety zone: 0.983 -> 0.993 in band with it). Without the
    plan's level the same loop is pushed off the plan."""
    m = synthetic_model(3, 3, n_steps=500, seed=4)
    u_plan, y_plan = _plan(m, 400)
    hi = float(y_plan[60:200].max()) + 0.005         # the plan peaks 0.005 below the band's top
    base = dict(horizon=72, control_horizon=72, move_blocking=6, head_blocking=1, head_steps=6,
                band_lo=np.full(3, 0.05), band_hi=np.full(3, hi), safety_zone=np.full(3, 0.04),
                du_weight=0.01, u_weight=2.0, u_nominal=np.full(3, 0.3),
                solver={"eps_abs": 1e-6, "eps_rel": 1e-6})
    z = Zone("z", tuple(m.boosters), tuple(m.nodes))
    assert (y_plan[61:121] > hi - 0.04).any()        # the plan enters the safety zone
    follows = ZoneQP(m, z, ZoneSettings(**base, u_plan=u_plan, ref_plan=y_plan, plan_lo=y_plan,
                                        plan_hi=y_plan))
    ys, us = _closed_loop(m, follows, u_plan, 60, 60)
    assert np.abs(us[60:] - u_plan[60:120]).max() < 0.01
    pushed = ZoneQP(m, z, ZoneSettings(**base, u_plan=u_plan, ref_plan=y_plan))
    ys0, us0 = _closed_loop(m, pushed, u_plan, 60, 60)
    assert np.abs(us0[60:] - u_plan[60:120]).max() > 0.015


def test_in_the_warm_up_the_plan_is_the_reference_past_the_band(net1):
    """Before the evaluation window (the warm-up the scenario does not judge) the reference
    and the levels the band rows admit are the plan's own EPANET response, past the band
    too (the plan's dosing there sets up the window: on a generated Battle of the Calibration
    Networks run over 48 h the nodes are fed in the first hours and only decay afterwards,
    and an MPC pulling them into the band then starved the window, 0.54 against the plan's
    0.81); from the window's first step on both are clipped into the band."""
    from dwqc_cli.config.bands import window_steps
    from dwqc_cli.control.inputs import Plan
    from dwqc_cli.control.zone import zone_settings
    path, _ = net1
    loaded, _net = pipeline.load_checked(path)
    sc = loaded.scenario
    dt = float(sc.time.control_step)
    K = int(round(sc.time.duration / dt))
    first = int(window_steps(sc, dt, K + 1)[0])
    assert first > 0, "the generated scenario has a warm-up"
    rng = np.random.default_rng(0)
    y = rng.uniform(0.0, 0.8, (K + 1, len(sc.monitored_ids)))   # in and out of the band
    plan = Plan(u=np.full((K, len(sc.boosters)), 0.3), y=y, source="test")
    zone = Zone("z", tuple(sc.booster_ids), tuple(sc.monitored_ids))
    eps = {n: 0.02 for n in sc.monitored_ids}
    st = zone_settings(sc, sc.controller, zone, eps, None, plan)
    lo, hi = st.band_lo, st.band_hi
    for a in (st.ref_plan, st.plan_lo, st.plan_hi):
        assert np.array_equal(a[:first], y[:first])
    assert np.array_equal(st.ref_plan[first:], np.clip(y[first:], lo, hi))
    assert np.array_equal(st.plan_lo[first:], np.maximum(y[first:], lo))
    assert np.array_equal(st.plan_hi[first:], np.minimum(y[first:], hi))


def test_a_horizon_that_ends_before_the_window_plays_the_plan(net1):
    """While no step of the look-ahead lies in the evaluation window there is nothing for the
    QPs to judge: every booster plays the plan shown on the plant (not the QPs' answer); from
    the first step whose horizon reaches the window the QPs decide."""
    from dwqc_cli import api
    path, _ = net1
    ov = {"controller.prediction_horizon": "2h", "controller.control_horizon": "2h",
          "evaluation.start": "12:00"}
    loaded, net = pipeline.load_checked(path, ov)
    sc = loaded.scenario
    dt = float(sc.time.control_step)
    until = int(round(12 * 3600 / dt)) - int(round(2 * 3600 / dt))
    res = api.run(path, overrides=ov)
    u = np.asarray(res.record.injection)
    plan = np.asarray(pipeline.controller_inputs(loaded, net).plan.u)
    n = min(len(u), len(plan))
    assert np.allclose(u[:until], plan[:until], atol=1e-9)
    assert not np.allclose(u[until:n], plan[until:n], atol=1e-3)


def test_the_qps_anchor_is_the_plans_model_input(net1):
    """The QPs' moves are the model's inputs (a SETPOINT booster's outlet), so their anchor is
    what those inputs were when the plan was played: a booster whose inflow was above its
    set-point is anchored at that outlet, not at the set-point (anchored below its inflow,
    the QP could only get there by lowering the boosters upstream)."""
    from dwqc_cli.control.inputs import Plan
    from dwqc_cli.control.zone import zone_settings
    from dwqc_cli.planning.replay import model_input_of
    path, _ = net1
    loaded, net = pipeline.load_checked(path)
    sc = loaded.scenario
    plan = pipeline.controller_inputs(loaded, net).plan
    responses.forget_runs()          # a fresh EPANET run, not the kept one
    run = run_schedule(sc, net, plan.u)
    want = model_input_of(sc, run)
    n = min(len(want), len(plan.u_model))
    assert np.allclose(plan.u_model[:n], want[:n], atol=1e-9)
    sp = np.array([b.type == "SETPOINT" for b in sc.boosters])
    assert np.all(plan.u_model[:, sp] >= plan.u[:len(plan.u_model), sp] - 1e-12)
    # the anchor follows u_model, not u
    other = Plan(u=plan.u, y=plan.y, source=plan.source, u_model=plan.u + 0.05)
    zone = Zone("z", tuple(sc.booster_ids), tuple(sc.monitored_ids))
    st = zone_settings(sc, sc.controller, zone, {n: 0.02 for n in sc.monitored_ids}, None, other)
    assert np.allclose(st.u_plan, np.asarray(plan.u) + 0.05)


def test_model_input_of_takes_the_outlet_where_a_setpoint_booster_passed_its_inflow():
    from types import SimpleNamespace
    from dwqc_cli.planning.replay import model_input_of
    sc = SimpleNamespace(boosters=[SimpleNamespace(type="SETPOINT"),
                                   SimpleNamespace(type="FLOWPACED")])
    applied = np.array([[0.3, 0.1], [0.3, 0.1], [0.3, 0.1]])
    outlet = np.array([[0.0, 0.0], [0.3, 0.5], [0.45, 0.6], [0.2, 0.7]])   # (K+1, B)
    run = SimpleNamespace(applied=applied, outlet=outlet)
    got = model_input_of(sc, run)
    assert np.allclose(got[:, 0], [0.3, 0.45, 0.3])     # max(set-point, outlet at step end)
    assert np.allclose(got[:, 1], 0.1)                  # a dose is the model's input as is


def test_a_booster_reaching_a_node_the_model_cannot_judge_plays_the_plan(net1):
    """Where the model's calibrated output-error bound at a node is wider than the node's band
    (a tank mixing a booster's water for hours beyond the model's memory: generated ky5 with
    dosing boosters, 0.30-0.68 mg/L, the MPC 0.87 in band against constant dosing's 0.95),
    every booster whose water reaches that node plays the plan and the node leaves the QPs;
    the others keep their agents. The run says which and why."""
    import dataclasses
    from dwqc_cli.control import build_controller
    from dwqc_cli.control.trust import blind_nodes
    path, _ = net1
    loaded, net = pipeline.load_checked(path)
    sc = loaded.scenario
    inputs = pipeline.controller_inputs(loaded, net)
    model = inputs.models["normal"]
    assert blind_nodes(sc, model) == {}                 # the identified Net1 model judges all
    inner = getattr(build_controller(sc, net, inputs), "inner", None)
    before = {b for a in inner.agents for b in a.zone.boosters}
    node = next(n for n in sc.monitored_ids if any(n in a.zone.nodes for a in inner.agents))
    oe = np.zeros((model.n_steps, model.n_outputs))
    oe[:, model.nodes.index(node)] = 0.5                # wider than the 0.2 mg/L band
    blurred = dataclasses.replace(model, output_error=oe)
    assert set(blind_nodes(sc, blurred)) == {node}
    inputs2 = dataclasses.replace(inputs, models={**inputs.models, "normal": blurred})
    ctrl = build_controller(sc, net, inputs2)
    inner2 = getattr(ctrl, "inner", ctrl)
    pinned = inner2.stats["pinned_boosters"]
    assert pinned and all(v == [node] for v in pinned.values())
    after = {b for a in inner2.agents for b in a.zone.boosters}
    assert after == before - set(pinned)
    assert all(node not in a.zone.nodes for a in inner2.agents)
    assert any("plays the plan" in w and node in w for w in inner2.stats["warnings"])


def test_the_distributed_mode_pins_a_booster_reaching_a_node_the_model_cannot_judge(net1):
    """mode distributed (the DSSRFMPC, whose fault-free state is its own): the same rule as
    the centralized and decentralized RFMPC's. The node leaves the fault-free state's QPs, the
    boosters whose water reaches it are in no agent and apply the plan step by step while no
    fault is known. (Generated ky5 with dosing boosters, distributed: 0.894 in band against
    constant dosing's 0.952 before, 0.952 after.)"""
    import dataclasses
    from types import SimpleNamespace
    from dwqc_cli.control import build_controller
    path, _ = net1
    loaded, net = pipeline.load_checked(path, {"controller.mode": "distributed"})
    sc = loaded.scenario
    inputs = pipeline.controller_inputs(loaded, net)
    model = inputs.models["normal"]
    inner = getattr(build_controller(sc, net, inputs), "inner", None)
    assert inner.stats["pinned_boosters"] == {}
    node = next(n for n in sc.monitored_ids if n in model.nodes)
    oe = np.zeros((model.n_steps, model.n_outputs))
    oe[:, model.nodes.index(node)] = 0.5                # wider than the 0.2 mg/L band
    blurred = dataclasses.replace(model, output_error=oe)
    # the generated Net1's plan is its constant dose: vary it, so that playing it is not
    # holding the initial value
    k = np.arange(np.asarray(inputs.plan.u).shape[0])[:, None]
    varied = np.asarray(inputs.plan.u) * (0.8 + 0.1 * np.sin(2 * np.pi * k / 7))
    inputs2 = dataclasses.replace(inputs, models={**inputs.models, "normal": blurred},
                                  plan=dataclasses.replace(inputs.plan, u=varied,
                                                           u_model=varied))
    ctrl = getattr(build_controller(sc, net, inputs2), "inner", None)
    pinned = ctrl.stats["pinned_boosters"]
    assert pinned and all(v == [node] for v in pinned.values())
    in_agents = {b for g in ctrl.agent_boosters.values() for b in g}
    assert not in_agents & set(pinned)
    normal = ctrl.sets[frozenset()]
    assert all(node not in q.zone.nodes for q in normal.qps.values() if q is not None)
    assert any("plays the plan" in w and node in w for w in ctrl.warnings)
    plan = inputs2.plan.u                               # (K, B) scenario order
    cols = [sc.booster_ids.index(b) for b in pinned]
    B, M = len(sc.boosters), len(sc.monitored_ids)
    hyd = inputs2.predicted[frozenset()]               # the plant as predicted: no fault
    for k in range(3):
        t = k * float(sc.time.control_step)
        meas = SimpleNamespace(chlorine=np.full(M, 0.3), injection=plan[max(k - 1, 0)],
                               flow=hyd.flow[hyd.at(t)], head=hyd.head[hyd.at(t)],
                               outlet=np.full(B, 0.3), inflow=np.full(B, 0.3))
        u = np.asarray(ctrl.make_step(t, meas))
        assert not ctrl.supervisor.known
        assert np.allclose(u[cols], plan[k, cols])


@pytest.mark.parametrize("mode", ["centralized", "distributed"])
def test_after_a_repair_each_booster_stays_between_its_plan_and_its_constant(net1, tmp_path,
                                                                              mode):
    """For the normal model's memory after a detected repair the output bias is the fault's
    water washing out, and a move beyond both values played on the nominal plant (the plan's,
    the constant dose) rests on it: each booster is kept between the two (generated Net3
    over 48 h with a 4 h break of its main: the MPC raised two boosters past both to lift
    nodes the repair's transport was about to refill, and put four others over the band:
    0.898 in band against constant dosing's 0.917; 0.920 with the box)."""
    import dataclasses
    import yaml
    from dwqc_cli.control import build_controller
    from dwqc_cli.simulate import run_closed_loop
    path, _ = net1
    doc = yaml.safe_load(path.read_text())
    doc["faults"] = [{"id": "break", "type": "pipe_break", "link": "10",
                      "start": "12:00", "end": "15:00"}]
    broken = tmp_path / "net1_break.yaml"
    broken.write_text(yaml.safe_dump(doc))
    over = {"controller.mode": mode}
    loaded, net = pipeline.load_checked(broken, over)
    sc = loaded.scenario
    inputs = pipeline.controller_inputs(loaded, net)
    # the generated Net1's plan is its constant dose: vary it in time, so that the box (one
    # value per booster and step) is an interval and the step it is read at matters
    k = np.arange(np.asarray(inputs.plan.u).shape[0])[:, None]
    const = np.array([b.initial for b in sc.boosters])
    umax = np.array([b.u_max for b in sc.boosters])
    plan = np.minimum(const * (1.1 + 0.1 * np.sin(2 * np.pi * k / 37 + np.arange(len(const)))),
                      umax)
    inputs = dataclasses.replace(inputs, plan=dataclasses.replace(inputs.plan, u=plan,
                                                                  u_model=plan))
    memory = int(inputs.models["normal"].terms.d.max()) + 1
    ctrl = build_controller(sc, net, inputs)
    rec = run_closed_loop(sc, net, ctrl, safety_zone=inputs.safety_zone)
    inner = getattr(ctrl, "inner", ctrl)
    kp = inner.outputs().kpis
    ev = [e for e in kp["operational_state_events"] if not e["faults"]]
    assert ev and ev[0]["time_s"] >= 15 * 3600          # the repair, detected
    stats = getattr(inner, "normal", inner).stats
    assert stats["repair_box_steps"] > 0
    dt = float(sc.time.control_step)
    k_rep = int(round(ev[0]["time_s"] / dt))
    u = np.asarray(rec.injection, float)                # (K, B) applied, scenario order
    ks = np.arange(k_rep, min(k_rep + memory, len(u), len(plan)))
    lo, hi = np.minimum(plan[ks], const), np.maximum(plan[ks], const)
    assert np.all((u[ks] >= lo - 1e-9) & (u[ks] <= hi + 1e-9))
    # where it binds it is at that step's plan (not the next step's, nor the constant)
    assert np.any((np.abs(u[ks] - plan[ks]) < 1e-9) & (np.abs(plan[ks] - const) > 1e-3)
                  & (np.abs(u[ks] - plan[np.minimum(ks + 1, len(plan) - 1)]) > 1e-6))


def test_the_plans_drift_is_how_the_models_miss_of_the_plan_moves_along_the_horizon():
    """The plan's EPANET response minus the model's prediction of the plan (its inputs as
    played) is the model's miss along the plan; the drift at step k0 is that miss from
    k0 + 1 on, less the miss at k0 (which the output bias measures), the last row held."""
    from types import SimpleNamespace
    from dwqc_cli.control.inputs import Plan
    from dwqc_cli.control.trust import plan_drift, plan_miss
    m = synthetic_model(3, 3, n_steps=300, seed=2)
    u, y = _plan(m, 200)
    k = np.arange(y.shape[0])[:, None]
    off = 0.1 * np.sin(2 * np.pi * k / 96 + np.arange(3)[None, :])   # what the model misses
    sc = SimpleNamespace(monitored_ids=list(m.nodes)[::-1])          # another node order
    plan = Plan(u=u, y=(y + off)[:, ::-1], source="test", u_model=u)
    miss = plan_miss(sc, m, plan, np.arange(3))
    assert np.allclose(miss, off, atol=1e-12)
    d = plan_drift(miss, 50, 24)
    assert d.shape == (24, 3) and np.allclose(d, off[51:75] - off[50])
    tail = plan_drift(miss, 190, 24)                                  # past the plan's end
    assert np.allclose(tail[-1], off[-1] - off[190])


def test_the_distributed_modes_fault_free_state_carries_the_plans_drift(net1):
    """mode distributed (the DSSRFMPC): the fault-free state's bias over the horizon is the
    estimate plus the plan's drift."""
    from dwqc_cli.control import build_controller
    from dwqc_cli.control.trust import plan_drift
    path, _ = net1
    loaded, net = pipeline.load_checked(path, {"controller.mode": "distributed"})
    sc = loaded.scenario
    inputs = pipeline.controller_inputs(loaded, net)
    ctrl = build_controller(sc, net, inputs)
    inner = getattr(ctrl, "inner", ctrl)
    assert inner.plan_miss is not None and np.abs(inner.plan_miss).max() > 0
    k0 = 30
    est = inner.estimators[frozenset()].at(k0, inner.H)
    assert np.allclose(inner._bias(frozenset(), k0), est + plan_drift(inner.plan_miss, k0, inner.H))


def test_a_misfit_node_left_out_of_the_qps_says_so():
    """kpis.json model_misfit_nodes: a node whose boosters play the plan because the model
    cannot judge it names them, instead of claiming the bias feedback handles it."""
    from dwqc_cli.results.misfits import model_misfits
    fit = {"states": {"normal": {
        "missed_nodes": {"A": {"reason": "r"}, "B": {"reason": "r"}},
        "nodes": {"A": {"output_error_bound_mean_mg_L": 0.5},
                  "B": {"output_error_bound_mean_mg_L": 0.02}}}}}
    got = {m["node"]: m for m in model_misfits(fit, {"A": 0.03, "B": 0.03},
                                               pinned={"b2": ["A"], "b1": ["A"]})}
    assert got["A"]["pinned_boosters"] == ["b1", "b2"]
    assert "play the plan" in got["A"]["handling"] and "b1, b2" in got["A"]["handling"]
    assert "pinned_boosters" not in got["B"] and "output-bias" in got["B"]["handling"]
    # a plan corrected by its EPANET replay (also the one with room for declared faults) says
    # so; the LP's own schedule or constant dosing do not
    from dwqc_cli.planning.replay import CONSTANT, LP, LP_CORRECTED, LP_FAULTS
    for source, said in ((f"{LP_CORRECTED} x1", True), (LP_FAULTS, True), (LP, False),
                         (CONSTANT, False)):
        h = {m["node"]: m for m in model_misfits(fit, {"A": 0.03, "B": 0.03},
                                                 plan_source=source)}["B"]["handling"]
        assert ("corrected by its EPANET replay" in h) == said, source


def test_a_declared_fault_is_in_how_the_plan_was_chosen_and_the_report_says_so(net1, tmp_path):
    """With a declared break, kpis.json says what each candidate held fault-free and with the
    break at every start, the plan is the best of both together, and the report's details say
    it in words with the same figures."""
    import json
    from dwqc_cli import api
    from dwqc_cli.planning.replay import CONSTANT
    path, _ = net1
    over = {"faults": [{"id": "b", "type": "pipe_break", "link": "10", "start": "13:00",
                        "end": "16:00"}]}
    res = api.simulate(path, tmp_path / "run", overrides=over, report=True)
    k = json.loads((res.run_dir / "kpis.json").read_text())
    held = k["feedforward"]["node_steps_held"]
    free, faulted = held["fault_free"], held["under_declared_faults"]
    assert set(free) == set(faulted) and len(free) >= 2 and CONSTANT in free
    best = max(free, key=lambda n: free[n] + faulted[n])
    assert free[k["feedforward"]["plan"]] + faulted[k["feedforward"]["plan"]] == \
        pytest.approx(free[best] + faulted[best], abs=0.1)
    html = next(res.run_dir.glob("*.html")).read_text()
    assert "starting every 2 h of the judged window" in html
    chosen = k["feedforward"]["plan"]
    assert f"{free[chosen]} / {faulted[chosen]:g}" in html
    # without the fault none of it
    plain = api.run(path).kpis
    assert "node_steps_held" not in plain["feedforward"]
