"""Cooperative distributed RFMPC pieces and the soft-switching QP on synthetic models."""

import numpy as np

from dwqc_cli.control.cooperation import CoopAgent, cooperate, decentralize, global_cost
from dwqc_cli.control.switching import BlendQP
from synthetic import synthetic_model
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSettings

SET = dict(horizon=36, control_horizon=36, move_blocking=6, slack_penalty=100.0,
           solver={"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 20000})


def _agents(m, k0, u_past, zones):
    qps = [ZoneQP(m, z, ZoneSettings(**SET)) for z in zones]
    out = []
    for qp in qps:
        cols = qp.bz

        def solve(plan, it, qp=qp):
            return qp.solve(k0, u_past, u_others=plan)
        out.append(CoopAgent(qp.zone.name, cols, solve))
    return qps, out


def test_cooperation_reaches_the_centralised_cost_on_coupled_zones():
    # two boosters reaching both nodes (coupled); the band is reachable (no slack), where the
    # Jacobi fixed point is the centralised optimum (with active soft band constraints the
    # nonsmooth exact penalty couples the agents and Jacobi may stop short of it)
    m = synthetic_model(2, 2, n_steps=300, seed=6)
    k0, u_past = 60, np.full((60, 2), 0.25)
    nodes = tuple(m.nodes)
    central = ZoneQP(m, Zone("c", tuple(m.boosters), nodes), ZoneSettings(**SET))
    sol_c = central.solve(k0, u_past)
    plan0 = np.tile(u_past[-1], (36, 1))
    pc = plan0.copy()
    pc[:, central.bz] = sol_c.U
    cost_c = global_cost(central, k0, u_past, None, pc, 100.0)
    # each agent: its own booster, every node (global objective)
    _, agents = _agents(m, k0, u_past, [Zone("a0", ("b0",), nodes), Zone("a1", ("b1",), nodes)])
    res = cooperate(agents, plan0, tolerance=1e-4, max_iterations=60, relaxation=0.5)
    cost_d = global_cost(central, k0, u_past, None, res.plan, 100.0)
    assert sol_c.slack.max() < 1e-6
    assert res.converged
    assert cost_d <= cost_c * 1.01 + 1e-6
    assert res.deltas[0] > res.deltas[-1]
    assert np.all(res.plan >= -1e-9) and np.all(res.plan <= 1 + 1e-9)


def test_no_exchange_costs_more_than_cooperation_on_coupled_zones():
    # the decentralised baseline: each agent assumes the other holds its last value
    m = synthetic_model(2, 2, n_steps=300, seed=6)
    k0, u_past = 60, np.full((60, 2), 0.25)
    nodes = tuple(m.nodes)
    central = ZoneQP(m, Zone("c", tuple(m.boosters), nodes), ZoneSettings(**SET))
    plan0 = np.tile(u_past[-1], (36, 1))
    zones = [Zone("a0", ("b0",), nodes), Zone("a1", ("b1",), nodes)]
    _, agents = _agents(m, k0, u_past, zones)
    seen = []
    for a in agents:
        a.solve = (lambda f: (lambda plan, it: (seen.append(plan.copy()), f(plan, it))[1]))(a.solve)
    dec = decentralize(agents, plan0, plan0)
    # every agent saw the other's boosters at the held value
    assert all(np.allclose(v, plan0) for v in seen)
    _, agents = _agents(m, k0, u_past, zones)
    coop = cooperate(agents, plan0, tolerance=1e-4, max_iterations=60, relaxation=0.5)
    c_dec = global_cost(central, k0, u_past, None, dec.plan, 100.0)
    c_coop = global_cost(central, k0, u_past, None, coop.plan, 100.0)
    assert dec.iterations == 1 and c_dec > 1.05 * c_coop


def test_decoupled_agents_need_no_averaging():
    links = [(0, 0), (1, 0), (2, 1), (3, 1)]
    m = synthetic_model(4, 2, n_steps=300, seed=5, links=links)
    k0, u_past = 60, np.full((60, 2), 0.25)
    _, agents = _agents(m, k0, u_past, [Zone("a0", ("b0",), ("n0", "n1")),
                                        Zone("a1", ("b1",), ("n2", "n3"))])
    for a in agents:
        a.coupled = False
    res = cooperate(agents, np.tile(u_past[-1], (36, 1)), 1e-4, 20, 0.5)
    assert res.converged and res.iterations <= 3


def test_blend_endpoints_are_the_two_controllers_and_omega_moves_between():
    m_old = synthetic_model(3, 2, n_steps=300, seed=6)
    m_new = synthetic_model(3, 2, n_steps=300, seed=9, state="f")
    k0, u_past = 80, np.full((80, 2), 0.3)
    old = ZoneQP(m_old, Zone("z", ("b0",), ("n0", "n1")), ZoneSettings(**SET))
    new = ZoneQP(m_new, Zone("z", ("b0",), ("n0", "n2")), ZoneSettings(**SET))
    plan = np.tile(u_past[-1], (36, 1))
    u_old = old.solve(k0, u_past, u_others=plan).U
    u_new = new.solve(k0, u_past, u_others=plan).U
    b0 = BlendQP(old, new).solve(k0, u_past, None, None, plan, 0.0).U
    b1 = BlendQP(old, new).solve(k0, u_past, None, None, plan, 1.0).U
    assert np.abs(b0 - u_old).max() < 1e-2   # per-row vs blocked band slack differ slightly
    assert np.abs(b1 - u_new).max() < 1e-2   # per-row vs blocked band slack differ slightly
    one = BlendQP(old, new)      # one blend per switch: set up once, updated per omega
    mids = [one.solve(k0, u_past, None, None, plan, w).U[0, 0] for w in (0.25, 0.5, 0.75)]
    fresh = [BlendQP(old, new).solve(k0, u_past, None, None, plan, w).U[0, 0] for w in (0.25, 0.5, 0.75)]
    assert one.setups == 1
    assert np.allclose(mids, fresh, atol=2e-3)
    lo, hi = sorted([u_old[0, 0], u_new[0, 0]])
    assert all(lo - 1e-2 <= x <= hi + 1e-2 for x in mids)
    # idle old controller: only the move penalty on that side
    bi = BlendQP(None, new).solve(k0, u_past, None, None, plan, 1.0).U
    assert np.abs(bi - u_new).max() < 1e-2   # per-row vs blocked band slack differ slightly


def test_global_cost_is_minimised_by_the_centralised_plan():
    # global_cost is the centralised QP's own objective: no plan in the box beats the
    # (accurately solved) centralised one, also with an infeasible tightened band (slack)
    m = synthetic_model(3, 2, n_steps=300, seed=4)
    k0, u_past = 70, np.full((70, 2), 0.3)
    s = {**SET, "slack_penalty": 3.0, "band_lo": 0.29, "band_hi": 0.31, "safety_zone": 0.0,
         "u_weight": 0.5}
    central = ZoneQP(m, Zone("c", tuple(m.boosters), tuple(m.nodes)), ZoneSettings(**s))
    sol = central.solve(k0, u_past)
    assert sol.slack.max() > 1e-3                       # the band needs slack here
    plan = np.tile(u_past[-1], (36, 1))
    pc = plan.copy()
    pc[:, central.bz] = sol.U
    best = global_cost(central, k0, u_past, None, pc)
    rng = np.random.default_rng(0)
    for _ in range(40):
        p = np.clip(pc + rng.normal(0, 0.02, pc.shape), 0, 1)
        p = np.repeat(p[::6], 6, axis=0)[:36]            # keep the 6-step move blocking
        assert global_cost(central, k0, u_past, None, p) >= best - 1e-6


def test_flow_levels_order_upstream_first_and_cut_cycles():
    from dwqc_cli.control.cooperation import flow_levels
    ups = {"b": {"a"}, "c": {"b", "a"}, "d": set()}
    assert flow_levels(["a", "b", "c", "d"], ups) == {"a": 0, "b": 1, "c": 2, "d": 0}
    # an upstream agent that is not iterating does not delay anyone
    assert flow_levels(["b", "c"], ups) == {"b": 0, "c": 1}
    lv = flow_levels(["x", "y"], {"x": {"y"}, "y": {"x"}})     # reversing flows: a cycle
    assert set(lv.values()) <= {0, 1}


def test_downstream_level_sees_the_upstream_plan_of_the_same_sweep():
    # b's best answer depends on a's plan (a feeds b); a ignores b. Upstream-first sweeps
    # settle in 2 iterations (one to solve, one to confirm), Jacobi needs one more
    cols_a, cols_b = np.array([0]), np.array([1])

    class S:
        def __init__(self, U):
            self.U = U

    def solve_a(plan, it):
        return S(np.full((4, 1), 0.5))

    def solve_b(plan, it):
        return S(0.5 * plan[:, cols_a])

    plan0 = np.full((4, 2), 0.2)
    gs = cooperate([CoopAgent("a", cols_a, solve_a, False, 0), CoopAgent("b", cols_b, solve_b, False, 1)],
                   plan0, 1e-9, 10, 0.5)
    jac = cooperate([CoopAgent("a", cols_a, solve_a, False, 0), CoopAgent("b", cols_b, solve_b, False, 0)],
                    plan0, 1e-9, 10, 0.5)
    assert gs.converged and gs.iterations == 2 and np.allclose(gs.plan[:, 1], 0.25)
    assert jac.converged and jac.iterations == 3 and np.allclose(jac.plan, gs.plan)
    # with what each QP reads declared (b reads a's column, a reads nothing), the first sweep
    # is already the fixed point: no confirmation sweep
    one = cooperate([CoopAgent("a", cols_a, solve_a, False, 0, deps=np.zeros(0, dtype=int)),
                     CoopAgent("b", cols_b, solve_b, False, 1, deps=cols_a)], plan0, 1e-9, 10, 0.5)
    assert one.converged and one.iterations == 1 and np.allclose(one.plan, gs.plan)
    # but not when the downstream one is solved first (it saw a's old trajectory)
    rev = cooperate([CoopAgent("a", cols_a, solve_a, False, 1, deps=np.zeros(0, dtype=int)),
                     CoopAgent("b", cols_b, solve_b, False, 0, deps=cols_a)], plan0, 1e-9, 10, 0.5)
    assert rev.iterations == 2 and np.allclose(rev.plan, gs.plan)
