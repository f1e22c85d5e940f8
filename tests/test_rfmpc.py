"""RFMPC zone QP and controller on synthetic models (plant = model) — behaviour, not timing."""

import numpy as np
import pytest

from dwqc_cli.control.feasibility import offset_boxes
from synthetic import synthetic_model
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSettings


def _zone(m, boosters=None, nodes=None):
    return Zone("z", tuple(boosters or m.boosters), tuple(nodes or m.nodes))


def _loop(m, qp, k_start=20, steps=60, u0=0.3, plant=None):
    """Closed loop with the model (or ``plant``) as the plant; returns (ys, us, sols)."""
    plant = plant or m
    B = m.n_inputs
    u_hist = np.full((k_start, B), u0)
    ys, sols = [], []
    for k0 in range(k_start, k_start + steps):
        # bias feedback from the plant's output at k0
        y_meas = plant.simulate(u_hist)[k0][qp.nz]
        y_model = m.simulate(u_hist)[k0][qp.nz]
        sol = qp.solve(k0, u_hist, bias=y_meas - y_model)
        u = u_hist[-1].copy()
        u[qp.bz] = sol.u_now
        u_hist = np.vstack([u_hist, u])
        ys.append(y_meas)
        sols.append(sol)
    return np.array(ys), u_hist, sols


def test_prediction_matches_model_contract():
    m = synthetic_model(3, 3, n_steps=400, seed=2)
    qp = ZoneQP(m, _zone(m, boosters=("b0", "b2")), ZoneSettings(horizon=60, control_horizon=60, prune=0.0))
    rng = np.random.default_rng(0)
    u_past = rng.uniform(0.2, 0.4, size=(100, 3))
    others = rng.uniform(0.2, 0.4, size=(60, 3))
    GT, f, _ = qp.prediction_terms(100, u_past, u_others=others)
    G, f_ref = m.prediction(100, 60, u_past)
    # decision columns of the zone's boosters; booster 1 is "other" and goes into f
    U = rng.uniform(0.2, 0.4, size=(60, 2))
    full = others.copy()
    full[:, [0, 2]] = U
    assert np.allclose(GT @ U.reshape(-1) + f, G @ full.reshape(-1) + f_ref, atol=1e-12)


def test_nominal_closed_loop_tracks_reference_without_slack():
    m = synthetic_model(4, 3, n_steps=500, seed=0)
    qp = ZoneQP(m, _zone(m), ZoneSettings(horizon=96, control_horizon=96, move_blocking=6,
                                           solver={"eps_abs": 1e-5, "eps_rel": 1e-5}))
    ys, us, sols = _loop(m, qp, steps=80)
    late = ys[40:]
    assert np.all(late >= 0.28 - 2e-3) and np.all(late <= 0.32 + 2e-3)
    assert np.abs(late.mean(axis=0) - 0.30).max() < 0.02   # 4 nodes, 3 boosters: a compromise
    assert max(s.slack.max() for s in sols[40:]) < 5e-4
    assert np.all(us >= 0) and np.all(us <= 1)


def test_warm_start_resolve_needs_few_iterations():
    m = synthetic_model(4, 3, n_steps=500, seed=1)
    qp = ZoneQP(m, _zone(m), ZoneSettings(horizon=96, control_horizon=96, move_blocking=6))
    _, u_hist, sols = _loop(m, qp, steps=30)
    again = qp.qp.solve()          # same data, warm from the solution just found
    assert again.iterations <= 15
    assert again.iterations < np.median([s.qp.iterations for s in sols[:5]])


def test_move_blocking_holds_moves_and_control_horizon():
    m = synthetic_model(2, 2, n_steps=300, seed=3)
    qp = ZoneQP(m, _zone(m), ZoneSettings(horizon=48, control_horizon=24, move_blocking=6))
    sol = qp.solve(30, np.full((30, 2), 0.3))
    U = sol.U
    for b in range(4):
        blk = U[b * 6:(b + 1) * 6]
        assert np.allclose(blk, blk[0])
    assert np.allclose(U[24:], U[23])          # held after the control horizon


def test_unreachable_band_uses_slack_reports_nodes_and_keeps_bounds():
    m = synthetic_model(3, 3, n_steps=400, seed=4)
    st = ZoneSettings(horizon=48, control_horizon=48, move_blocking=6, u_max=np.full(3, 0.05))
    qp = ZoneQP(m, _zone(m), st)
    sol = qp.solve(50, np.full((50, 3), 0.05))
    assert sol.qp.status.startswith("solved")
    assert len(sol.infeasible_nodes()) == 3           # every node below its band
    assert np.all(sol.U <= 0.05 + 1e-6)
    assert sol.slack.max() > 0.1


def test_active_booster_constraint_keeps_setpoint_above_inflow():
    m = synthetic_model(2, 2, n_steps=400, seed=5, series=[(0, 1)], links=[(0, 0), (1, 1), (1, 0)])
    st = ZoneSettings(horizon=48, control_horizon=48, move_blocking=3, band_lo=np.array([0.0, 0.0]),
                      band_hi=np.array([1.0, 1.0]), safety_zone=np.zeros(2),
                      reference=np.array([0.6, 0.05]), active_margin=0.01)
    qp = ZoneQP(m, _zone(m), st)
    u_past = np.full((60, 2), 0.5)
    sol = qp.solve(60, u_past)
    Gi, fi = m.inflow_prediction(60, 48, u_past)
    inflow = (Gi @ sol.U.reshape(-1) + fi).reshape(48, 2)[:, 1]
    assert np.all(sol.U[:, 1] >= inflow + 0.01 - 1e-3)
    # without the constraint the downstream booster would go lower
    qp2 = ZoneQP(m, _zone(m), ZoneSettings(**{**st.__dict__, "active_constraints": False}))
    assert qp2.solve(60, u_past).U[:, 1].min() < sol.U[:, 1].min() - 0.05


def test_feasible_boxes_nest_and_shrink_by_the_safety_zone():
    m = synthetic_model(2, 2, n_steps=300, seed=6)
    z = _zone(m)
    args = dict(horizon=36, starts=np.arange(0, 36, 6), u_ref=np.full(2, 0.3), u_min=np.zeros(2),
                u_max=np.ones(2))
    feas = offset_boxes(m, z, 40, lo=np.full(2, 0.25), hi=np.full(2, 0.35), **args)
    rob = offset_boxes(m, z, 40, lo=np.full(2, 0.28), hi=np.full(2, 0.32), **args)
    assert np.all(np.isfinite(feas))
    ok = np.isfinite(rob).all(axis=1)          # the tightened set may be empty at some node
    assert np.all(feas[ok, 0] <= rob[ok, 0] + 1e-9) and np.all(rob[ok, 1] <= feas[ok, 1] + 1e-9)
    assert np.all(feas[ok, 1] - feas[ok, 0] > rob[ok, 1] - rob[ok, 0])
    # an input bound that cannot reach the band makes the set empty (NaN box), no exception
    none = offset_boxes(m, z, 40, horizon=36, starts=np.arange(0, 36, 6), u_ref=np.zeros(2), u_min=np.zeros(2),
                        u_max=np.full(2, 1e-3), lo=np.full(2, 0.28), hi=np.full(2, 0.32))
    assert none.shape == (2, 2)


def test_step_data_exposes_blendable_qp():
    m = synthetic_model(2, 2, n_steps=300, seed=7)
    qp = ZoneQP(m, _zone(m), ZoneSettings(horizon=24, control_horizon=24, move_blocking=3))
    u_past = np.full((40, 2), 0.3)
    d1 = qp.step_data(40, u_past)
    d2 = qp.step_data(40, u_past, bias=np.array([0.02, -0.01]))
    w = 0.5
    blend = {k: (1 - w) * d1[k] + w * d2[k] for k in ("q", "Ax")}
    blend["l"] = np.maximum(d1["l"], d2["l"]) if False else (1 - w) * d1["l"] + w * d2["l"]
    blend["u"] = (1 - w) * d1["u"] + w * d2["u"]
    sol = qp.solve(40, u_past, data=blend)
    assert sol.qp.status.startswith("solved")
    assert d1["A"].shape == (qp.mrows, qp.n)


def test_block_starts_fine_head_then_coarse_moves():
    from dwqc_cli.control.prediction import block_starts
    assert block_starts(288, 12).tolist() == list(range(0, 288, 12))
    s = block_starts(288, 12, head_blocking=1, head_steps=6)
    assert s[:7].tolist() == [0, 1, 2, 3, 4, 5, 6] and s[7] == 18 and s[-1] == 282
    assert np.all(np.diff(s)[6:] == 12) and s.size == 6 + 24
    # a head longer than the control horizon just gives the fine moves
    assert block_starts(10, 12, head_blocking=2, head_steps=40).tolist() == [0, 2, 4, 6, 8]


def test_fine_head_moves_are_free_and_coarse_tail_is_held():
    from synthetic import synthetic_model
    m = synthetic_model(2, 1, n_steps=400, seed=3)
    z = Zone("z", tuple(m.boosters), tuple(m.nodes))
    qp = ZoneQP(m, z, ZoneSettings(horizon=72, control_horizon=72, move_blocking=12,
                                   head_blocking=1, head_steps=6))
    sol = qp.solve(60, np.full((60, 1), 0.6))
    U = sol.U[:, 0]
    assert qp.nb == 6 + 6
    for a, b in [(6, 18), (18, 30), (66, 72)]:
        assert np.ptp(U[a:b]) < 1e-9          # held over each coarse block


def test_model_inputs_take_an_inactive_setpoint_boosters_outlet():
    """The model's regressors are the boosters' outlets: a SETPOINT booster whose inflow
    exceeded its set-point delivered the inflow, and the history says so; an active one, a
    FLOWPACED one and a missing reading keep the applied value."""
    from types import SimpleNamespace

    from dwqc_cli.control.estimation import model_inputs
    q = np.array([0.9, 0.52, 0.30, 0.8, np.nan])          # network node quality, mg/L
    meas = SimpleNamespace(node_quality=q)
    applied = np.array([0.40, 0.35, 0.20, 0.10])
    setpoint = np.array([True, True, False, True])
    idx = np.array([1, 2, 3, 4])                           # booster k -> node index
    got = model_inputs(applied, meas, setpoint, idx)
    np.testing.assert_allclose(got, [0.52, 0.35, 0.20, 0.10])
    np.testing.assert_allclose(model_inputs(applied, SimpleNamespace(), setpoint, idx), applied)


def test_an_inflow_above_u_max_does_not_pull_the_booster_upstream_down():
    """A SETPOINT booster cannot lower what flows in: where its predicted inflow exceeds its
    ``u_max`` its outlet (the model's input) may be that inflow, so the active-booster rows
    do not force the booster upstream down (generated ky2 with two boosters: 0.45 in band
    against constant dosing's 0.63 before). The set-point applied stays within u_max."""
    m = synthetic_model(2, 2, n_steps=400, seed=5, series=[(0, 1)], links=[(0, 0), (1, 1), (1, 0)])
    st = ZoneSettings(horizon=48, control_horizon=48, move_blocking=3,
                      band_lo=np.array([0.4, 0.0]), band_hi=np.array([0.6, 1.0]),
                      safety_zone=np.zeros(2), reference=np.array([0.5, 0.3]),
                      u_min=np.zeros(2), u_max=np.array([1.0, 0.3]), active_margin=0.01)
    qp = ZoneQP(m, _zone(m), st)
    u_past = np.full((60, 2), 0.5)
    sol = qp.solve(60, u_past)
    assert sol.slack[:, 0].max() < 1e-3                 # node 0 kept in band by booster 0
    assert sol.U[:, 0].min() > 0.4
    assert np.all(sol.U[:, 1] <= 0.3 + 1e-12)           # the set-point within its bounds
    # the cap is the predicted inflow (+ margin) where that is above u_max
    d = qp.step_data(60, u_past)
    cap = d["u"][qp.r_v:qp.r_s].reshape(qp.nb, qp.Bz)
    assert np.all(cap[:, 0] == 1.0) and cap[:, 1].max() > 0.4
