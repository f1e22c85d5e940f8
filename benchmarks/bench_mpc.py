"""Benchmark the RFMPC: one zone-QP step (Hp = Hc = 24 h at 5 min) on a synthetic model shaped
like a benchmark zone, optionally the same QP written naively in cvxpy (rebuilt every step),
and the whole 48 h decentralized scenario in closed loop against EPANET.

    python benchmarks/bench_mpc.py [--steps 60] [--scenario scenarios/normal_decentralized.yaml]
                                   [--no-scenario] [--cvxpy]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dwqc_cli.control.synthetic import synthetic_model
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSettings


def bench_step(steps: int, blocking: int, nodes: int = 4, boosters: int = 3) -> dict:
    m = synthetic_model(nodes, boosters, n_steps=400 + steps, series=[(0, 1)])
    qp = ZoneQP(m, Zone("z", m.boosters, m.nodes),
                ZoneSettings(horizon=288, control_horizon=288, move_blocking=blocking,
                             slack_penalty=100.0, solver={"eps_abs": 1e-4, "eps_rel": 1e-3}))
    up = np.full((50, boosters), 0.3)
    ms, it, wall = [], [], []
    for k0 in range(50, 50 + steps):
        t = time.perf_counter()
        sol = qp.solve(k0, up)
        wall.append((time.perf_counter() - t) * 1e3)
        up = np.vstack([up, sol.u_now])
        ms.append(sol.qp.solve_ms)
        it.append(sol.qp.iterations)
    k = min(10, steps // 2)
    return {"median_solve_ms": float(np.median(ms[k:])), "median_step_ms": float(np.median(wall[k:])),
            "median_iterations": float(np.median(it[k:])), "qp": qp, "u_past": up}


def bench_cvxpy(qp: ZoneQP, u_past: np.ndarray, steps: int) -> float | None:
    try:
        import cvxpy as cp
    except ImportError:
        return None
    times = []
    k0 = len(u_past)
    for j in range(steps):
        t = time.perf_counter()
        GT, f, _ = qp.prediction_terms(k0, u_past)
        v = cp.Variable(GT.shape[1])
        s = cp.Variable(GT.shape[0], nonneg=True)
        y = GT @ v + f
        r = np.tile(qp.ref, qp.H)
        D = qp._blocks_D()
        e = np.zeros(GT.shape[1])
        e[:qp.Bz] = u_past[-1, qp.bz]
        obj = cp.sum_squares(y - r) + qp.s.du_weight * cp.sum_squares(D @ v - e) + qp.s.slack_penalty * cp.sum(s)
        cons = [y + s >= np.tile(qp.lo_t, qp.H), y - s <= np.tile(qp.hi_t, qp.H), v >= 0, v <= 1]
        cp.Problem(cp.Minimize(obj), cons).solve(solver=cp.OSQP, eps_abs=1e-4, eps_rel=1e-3)
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--scenario", default="scenarios/normal_decentralized.yaml")
    ap.add_argument("--no-scenario", action="store_true")
    ap.add_argument("--cvxpy", action="store_true")
    a = ap.parse_args()
    for blk in (12, 6, 1):
        r = bench_step(a.steps, blk)
        print(f"zone QP (4 nodes, 3 boosters, Hp=Hc=288, blocking {blk:2d}): median solve "
              f"{r['median_solve_ms']:.2f} ms, step {r['median_step_ms']:.2f} ms, "
              f"iterations {r['median_iterations']:.0f}")
        if a.cvxpy and blk == 12:
            c = bench_cvxpy(r["qp"], r["u_past"], 10)
            if c is None:
                print("cvxpy not installed (pip install -e .[bench])")
            else:
                print(f"naive cvxpy (rebuilt each step): {c:.1f} ms/step, ratio {c / r['median_step_ms']:.1f}x")
    if not a.no_scenario:
        from dwqc_cli import api
        t = time.perf_counter()
        res = api.simulate(a.scenario, "runs/bench_mpc", report=False)
        s = res.kpis["solver"]
        print(f"{a.scenario}: wall {time.perf_counter() - t:.1f} s (closed loop "
              f"{res.record.wall_s:.1f} s), solver median {s['median_ms']:.2f} ms, "
              f"mean iterations {s['mean_iterations']:.0f}, in band "
              f"{res.kpis['in_band_fraction_overall']:.3f}")


if __name__ == "__main__":
    main()
