"""DSSRFMPC against EPANET: pipe17 soft vs hard, distributed vs centralised cost, pipe25
emergency, residual detection in closed loop, wall time.

    python benchmarks/bench_dssrfmpc.py [--hp 3] [--hours 14] [--blocking 3] [--agents region]
                                        [--cases soft,hard,coop,pipe25,residual]

Uses the identified models of each scenario (``api.models_for``, cached in .dwqc-cache) and
overrides the controller's horizon / duration so that it runs on a laptop; ``--hp 24 --hours
48 --blocking 12`` is the thesis set-up (slow until the zone QPs are faster)."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import RFMPCSettings
from dwqc_cli import pipeline
from dwqc_cli.control import build_controller
from dwqc_cli.plant import read_network
from dwqc_cli.results.kpis import compute_kpis
from dwqc_cli.simulate import run_closed_loop

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def run(name: str, a, **ctrl):
    loaded = load_scenario(ROOT / "scenarios" / f"{name}.yaml")
    net = read_network(loaded.scenario.network)
    models = api.models_for(loaded, net)
    sc = loaded.scenario
    base = sc.controller.model_dump() if isinstance(sc.controller, RFMPCSettings) else {}
    base.update(prediction_horizon=a.hp * 3600, control_horizon=a.hp * 3600,
                move_blocking=a.blocking, agents=a.agents, feasibility_every=0)
    for k, v in ctrl.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    c = RFMPCSettings(**base)
    sc = sc.model_copy(update={"controller": c, "time": sc.time.model_copy(update={"duration": a.hours * 3600}),
                               "evaluation": sc.evaluation.model_copy(update={"end": min(a.hours, 30) * 3600})})
    t0 = time.perf_counter()
    ctrl_ = build_controller(sc, net, pipeline.controller_inputs(replace(loaded, scenario=sc), net,
                                                                 models=models))
    t1 = time.perf_counter()
    rec = run_closed_loop(sc, net, ctrl_)
    t2 = time.perf_counter()
    return ctrl_, rec, compute_kpis(rec), t1 - t0, t2 - t1


def jumps(rec, events, after: bool = False):
    """Largest booster change in the hour around each switch (per 'switch' event time):
    centred on it, or (``after``) the hour from the step before it on."""
    out = []
    t = rec.times
    for tt in sorted({e["time_s"] for e in events if e.get("event") == "switch"}):
        w = ((t >= tt - 300) & (t <= tt + 3600)) if after else ((t >= tt - 1800) & (t <= tt + 1800))
        u = rec.injection[w]
        out.append((tt / 3600, float(np.nanmax(np.abs(np.diff(u, axis=0)))) if len(u) > 1 else 0.0))
    return out


def violations(rec, sc, t_from, t_to):
    mon = sc.monitored_ids
    lo = np.array([sc.band_of(n).low for n in mon])
    hi = np.array([sc.band_of(n).high for n in mon])
    w = (rec.times >= t_from) & (rec.times <= t_to)
    y = rec.chlorine[w]
    return (y < lo) | (y > hi)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--hp", type=float, default=3.0)
    p.add_argument("--hours", type=float, default=14.0)
    p.add_argument("--blocking", type=int, default=3)
    p.add_argument("--agents", default="region")
    p.add_argument("--cases", default="soft,hard,coop,pipe25,residual")
    p.add_argument("--coop-hours", type=float, default=10.0, help="length of the coop comparison")
    a = p.parse_args()
    cases = a.cases.split(",")
    print(f"Hp = Hc = {a.hp} h, {a.hours} h runs, move blocking {a.blocking}, agents {a.agents}")
    res = {}
    for mode in ("soft", "hard"):
        if mode in cases:
            ctrl, rec, k, tb, tl = run("pipe17_break", a, switching={"mode": mode})
            res[mode] = (ctrl, rec)
            print(f"\n## pipe17_break {mode}: in band [6,{min(a.hours, 30):g}] h = "
                  f"{k['in_band_fraction_overall']:.4f}; build {tb:.1f} s, loop {tl:.1f} s; "
                  f"median coop iterations {ctrl.summary()['cooperation_iterations_median']}")
            print("   per node:", {n: round(v, 3) for n, v in k["in_band_fraction"].items()})
            for e in ctrl.supervisor.events:
                if e.get("zone") in (None, "8+10", "10", "8"):
                    print("   ", {x: e[x] for x in e if x != "time_s"})
            print("   largest booster change in the hour around each switch (centred):",
                  [(round(h, 2), round(j, 4)) for h, j in jumps(rec, ctrl.supervisor.events)])
            print("   ... in the hour from the switch on:",
                  [(round(h, 2), round(j, 4)) for h, j in jumps(rec, ctrl.supervisor.events, after=True)])
    if "soft" in res and "hard" in res:
        sc = res["soft"][0].scenario
        vs = violations(res["soft"][1], sc, 9.5 * 3600, 13 * 3600)
        vh = violations(res["hard"][1], sc, 9.5 * 3600, 13 * 3600)
        print(f"\n## soft vs hard, 9:30-13:00: band violations (node-steps) soft {int(vs.sum())}, "
              f"hard {int(vh.sum())}, soft-only {int((vs & ~vh).sum())}")
    if "coop" in cases:
        print(f"\n## normal.yaml's plant, distributed vs centralised ({a.coop_hours:g} h from 0 h; the "
              "centralised QP of each step solved to 1e-6; cost = its exact objective)")
        a2 = argparse.Namespace(**{**vars(a), "hours": a.coop_hours})
        variants = [("no exchange (decentralised)", {"exchange": False}, {}),
                    ("sweeps", {}, {}),
                    ("sweeps + prices", {"prices": True}, {}),
                    ("sweeps, agents to 1e-6", {"tolerance": 1e-3}, {"solver_tolerance": 1e-6}),
                    ("sweeps + prices, agents to 1e-6", {"prices": True, "tolerance": 1e-3},
                     {"solver_tolerance": 1e-6}),
                    ("coupled inputs", {"coupled_inputs": True}, {}),
                    ("coupled inputs, agents to 1e-5", {"coupled_inputs": True, "tolerance": 1e-3},
                     {"solver_tolerance": 1e-5})]
        for label, coop, extra in variants:
            ctrl, rec, k, tb, tl = run("normal", a2, mode="distributed",
                                       cooperation={"compare_centralized": True, **coop}, **extra)
            rows = [r for r in ctrl.coop_rows if r.get("cost_centralized", 0) > 0]
            r = np.array([x["cost"] / x["cost_centralized"] for x in rows])
            it = np.array([x["iterations"] for x in rows])
            rt = np.array([x["cost_centralized_at_tolerance"] / x["cost_centralized"] for x in rows])
            print(f"   {label:34s} steps {len(r)}: cost within 1% {np.mean(r <= 1.01):.3f}, "
                  f"within 0.1% {np.mean(r <= 1.001):.3f}, ratio median {np.median(r):.4f} "
                  f"p95 {np.percentile(r, 95):.4f}; iterations median {np.median(it):.0f} max "
                  f"{it.max()}; converged {np.mean([x['converged'] for x in rows]):.2f}; loop {tl:.1f} s")
            print(f"   {'':34s} (centralised at the agents' tolerance: within 1% {np.mean(rt <= 1.01):.3f}, "
                  f"median {np.median(rt):.4f})")
        for mode in ("centralized", "decentralized"):
            ctrl, rec, k, tb, tl = run("normal", a2, mode=mode)
            print(f"   {mode}: in band {k['in_band_fraction_overall']}, loop {tl:.1f} s")
    if "pipe25" in cases:
        ctrl, rec, k, tb, tl = run("pipe25_break", a)
        print(f"\n## pipe25_break: in band {k['in_band_fraction_overall']:.4f}; per node "
              f"{ {n: round(v, 3) for n, v in k['in_band_fraction'].items()} }")
        for e in ctrl.supervisor.events:
            if e.get("event") != "engaged":
                print("   ", {x: e[x] for x in e if x != "time_s"})
        for u in ctrl.unserved():
            print(f"    unserved node {u['node']} (zone {u['zone']}, state {u['state']}): from "
                  f"{u['from_h']:.2f} h to {u['until_h']:.2f} h = {u['duration_h']:.2f} h, out of band "
                  f"{u['out_of_band_h']:.2f} h")
    if "residual" in cases:
        ctrl, rec, k, tb, tl = run("pipe17_break", a, fault_detection={"mode": "residual"})
        ass = [e for e in ctrl.supervisor.events if e["event"] == "assessed"]
        print("\n## residual detector in closed loop (pipe17):",
              [(round(e["time_h"], 3), e["faults"]) for e in ass])
        a4 = argparse.Namespace(**{**vars(a), "hours": 48.0})
        ctrl, rec, k, tb, tl = run("normal_centralized", a4, mode="distributed",
                                   fault_detection={"mode": "residual"})
        print("   48 h normal run, false alarms:",
              [e for e in ctrl.supervisor.events if e["event"] == "assessed"], f"loop {tl:.1f} s")


if __name__ == "__main__":
    main()
