"""Benchmark the RFMPC: one zone-QP step (Hp = Hc = 24 h at 5 min) on a synthetic model shaped
like a benchmark zone and on the benchmark's identified zones (the controller's settings: 1 h
blocking, band rows every step for 3 h then every 30 min, exact penalty 3), optionally the same
QP written naively in cvxpy (rebuilt every step), and the whole 48 h decentralized scenario in
closed loop against EPANET. Wall and CPU (process) time are both printed: the machine is shared.

    python benchmarks/bench_mpc.py [--steps 60] [--scenario scenarios/normal.yaml]
                                   [--no-scenario] [--cvxpy] [--no-real]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from dwqc_cli.config.models import RFMPCSettings
from dwqc_cli.control.zoneqp import Zone, ZoneQP, ZoneSettings

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from synthetic import synthetic_model  # noqa: E402  (test helper, not shipped in the package)


# the controller's defaults (dwqc_cli.control.rfmpc.zone_settings with RFMPCSettings())
_TOL = RFMPCSettings().solver_tolerance
SETTINGS = dict(horizon=288, control_horizon=288, slack_penalty=3.0, band_full=36, band_every=6,
                prune=1e-3, solver={"eps_abs": _TOL, "eps_rel": 10 * _TOL, "scaling": 0})


def bench_step(steps: int, blocking: int, nodes: int = 4, boosters: int = 3, model=None,
               zone: Zone | None = None, k_start: int = 50, head: tuple[int, int] = (0, 0)) -> dict:
    m = model or synthetic_model(nodes, boosters, n_steps=400 + steps, series=[(0, 1)])
    zone = zone or Zone("z", m.boosters, m.nodes)
    qp = ZoneQP(m, zone, ZoneSettings(move_blocking=blocking, head_blocking=head[0],
                                      head_steps=head[1], **SETTINGS))
    up = np.full((k_start, m.n_inputs), 0.3)
    ms, it, wall, cpu = [], [], [], []
    for k0 in range(k_start, k_start + steps):
        t, c = time.perf_counter(), time.process_time()
        sol = qp.solve(k0, up)
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
        u = up[-1].copy()
        u[qp.bz] = sol.u_now
        up = np.vstack([up, u])
        ms.append(sol.qp.solve_ms)
        it.append(sol.qp.iterations)
    k = min(10, steps // 2)
    return {"median_solve_ms": float(np.median(ms[k:])), "median_step_ms": float(np.median(wall[k:])),
            "median_step_cpu_ms": float(np.median(cpu[k:])),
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
        rb = qp.rband
        v = cp.Variable(GT.shape[1])
        s = cp.Variable(qp.ns * qp.Nz, nonneg=True)
        S = qp._slack_select(qp.Nz)[rb]
        y = GT @ v + f
        r = np.tile(qp.ref, qp.H)
        D = qp._blocks_D()
        e = np.zeros(GT.shape[1])
        e[:qp.Bz] = u_past[-1, qp.bz]
        w = np.tile(qp.w, qp.H)
        obj = (cp.sum(cp.multiply(w, cp.square(y - r))) + qp.s.du_weight * cp.sum_squares(D @ v - e)
               + qp.s.slack_penalty * cp.sum(s) + qp.s.slack_quadratic * cp.sum_squares(s))
        yb = GT[rb] @ v + f[rb]
        nt = rb.size // qp.Nz
        cons = [yb + S @ s >= np.tile(qp.lo_t, nt), yb - S @ s <= np.tile(qp.hi_t, nt),
                v >= np.tile(qp._u_min, qp.nb), v <= np.tile(qp._u_max, qp.nb)]
        cp.Problem(cp.Minimize(obj), cons).solve(solver=cp.OSQP, eps_abs=_TOL, eps_rel=10 * _TOL)
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--scenario", default="scenarios/normal.yaml")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--no-scenario", action="store_true")
    ap.add_argument("--cvxpy", action="store_true")
    a = ap.parse_args()
    for blk in (12, 6, 1):
        r = bench_step(a.steps, blk)
        print(f"zone QP (4 nodes, 3 boosters, Hp=Hc=288, blocking {blk:2d}): median solve "
              f"{r['median_solve_ms']:.2f} ms, step {r['median_step_ms']:.2f} ms "
              f"(cpu {r['median_step_cpu_ms']:.2f} ms), iterations {r['median_iterations']:.0f}")
        if a.cvxpy and blk == 12:
            c = bench_cvxpy(r["qp"], r["u_past"], 10)
            if c is None:
                print("cvxpy not installed (pip install -e .[bench])")
            else:
                print(f"naive cvxpy (rebuilt each step): {c:.1f} ms/step, ratio {c / r['median_step_ms']:.1f}x")
    if not a.no_real:
        from dwqc_cli import api
        loaded, net = api.load_checked(a.scenario)
        model = api.models_for(loaded, net)["normal"]
        zones = [Zone("2_5_20", ("2", "5", "20"), ("3", "6", "7", "22", "23", "27", "4", "13")),
                 Zone("10", ("10",), ("9", "11", "12")), Zone("14", ("14",), ("15", "16"))]
        for z in zones:
            # the scenario's blocking (normal.yaml: 5 min moves for 30 min, then 2 h)
            c = loaded.scenario.controller
            dt = loaded.scenario.time.control_step
            head = (c.head_blocking, int(round(c.head_span / dt)))
            r = bench_step(a.steps, c.moves_every(300.0), model=model, zone=z, k_start=72, head=head)
            print(f"benchmark zone {z.name:7s} ({len(z.nodes)} nodes, {len(z.boosters)} boosters, "
                  f"Hp=Hc=288, {head[1]} x {head[0]} + {c.moves_every(300.0)}-step moves): median solve "
                  f"{r['median_solve_ms']:.2f} ms, step "
                  f"{r['median_step_ms']:.2f} ms (cpu {r['median_step_cpu_ms']:.2f} ms), "
                  f"iterations {r['median_iterations']:.0f}")
            if a.cvxpy:
                c = bench_cvxpy(r["qp"], r["u_past"], 5)
                if c is not None:
                    print(f"  naive cvxpy (rebuilt each step): {c:.1f} ms/step, ratio "
                          f"{c / r['median_step_ms']:.1f}x")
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
