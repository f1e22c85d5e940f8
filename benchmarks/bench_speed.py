"""Issue 16 (speed): the main job and normal.yaml, stage by stage and per control step, as
ratios to a plain EPANET run of the same network in the same process.

    python benchmarks/bench_speed.py [--scenarios pipe17_break normal] [--repeat 3] [--report]

For each scenario (models and partition from the cache: run it once first, or see the cold
measurement in benchmarks/README.md) the script alternates, ``--repeat`` times: a plain EPANET
run (hydraulics + quality, 48 h, no dwqc code: ``plant.plain_epanet_run_seconds``) and
``api.simulate`` into a temp directory (report.html with ``--report``). Each figure is the
median over the repeats, in seconds and as a multiple of the plain run measured next to it,
so a loaded machine (the caption prints the load average) inflates both alike; ``cpu`` is the
process CPU time of the whole ``api.simulate`` (steadier than wall on a shared machine).

The per-step table splits the closed loop: the zone QPs' term assembly (``ZoneQP.step_data``:
prediction terms, Hessian and constraint values), OSQP's update (matrix values: it
refactorises) and solve, the rest of the controller (supervisor, estimators, cooperation,
records) and the plant (EPANET steps, faults, measurements). ``controller step`` is the
controller's own median wall time per control step, all agents included (kpis.json
``solver.controller_step_median_ms``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent


class Timers:
    """Wall time spent in some methods (accumulated), installed by wrapping them."""

    def __init__(self):
        self.s = defaultdict(float)
        self.n = defaultdict(int)
        self._undo = []

    def wrap(self, owner, name: str, label: str) -> None:
        f = getattr(owner, name)
        timers = self

        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                timers.s[label] += time.perf_counter() - t
                timers.n[label] += 1
        setattr(owner, name, timed)
        self._undo.append((owner, name, f))

    def remove(self) -> None:
        for owner, name, f in reversed(self._undo):
            setattr(owner, name, f)
        self._undo.clear()


def install(t: Timers) -> None:
    from dwqc_cli.control.zoneqp import ZoneQP
    from dwqc_cli.plant.epanet_plant import EpanetPlant
    from dwqc_cli.solver.qp import QPProblem

    t.wrap(ZoneQP, "step_data", "assembly")
    t.wrap(QPProblem, "update", "osqp update")
    t.wrap(QPProblem, "solve", "osqp solve")
    t.wrap(EpanetPlant, "step", "plant")


def one(scenario: Path, report: bool, profile: bool) -> dict:
    from dwqc_cli import api
    from dwqc_cli.plant import plain_epanet_run_seconds, read_network

    loaded = api.load(scenario)
    net = read_network(loaded.scenario.network)
    plain = plain_epanet_run_seconds(net.path)
    t = Timers()
    if profile:
        install(t)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            res = api.simulate(loaded, Path(tmp) / "run", report=report)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            man = json.loads((res.run_dir / "manifest.json").read_text())
    finally:
        t.remove()
    solver = res.kpis.get("solver") or {}
    out = {"plain": plain, "wall": wall, "cpu": cpu, "in_band": res.kpis.get("in_band_fraction_overall"),
           "step_ms": solver.get("controller_step_median_ms"),
           "steps": len(res.record.step_seconds), **man["stages_s"]}
    for k, v in t.s.items():
        out["t:" + k] = v
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", default=["pipe17_break", "normal"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--report", action="store_true", help="also write report.html")
    ap.add_argument("--root", default=str(ROOT), help="tree whose scenarios/ are run")
    args = ap.parse_args()
    con = Console()
    import dwqc_cli
    load = os.getloadavg()
    con.print(f"dwqc from {Path(dwqc_cli.__file__).parent}; {os.cpu_count()} cores, load average "
              f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} at start")
    med = statistics.median
    for name in args.scenarios:
        sc = Path(args.root) / "scenarios" / f"{name}.yaml"
        one(sc, args.report, profile=False)                       # warms the caches
        rows = [one(sc, args.report, profile=bool(i % 2)) for i in range(2 * args.repeat)]
        plain = med(r["plain"] for r in rows)
        timed = [r for i, r in enumerate(rows) if not i % 2]      # no timers installed
        prof = [r for i, r in enumerate(rows) if i % 2]
        tab = Table(title=f"{name}: stages (median of {args.repeat}, no profiling timers); "
                          f"plain EPANET {plain * 1e3:.1f} ms; load {os.getloadavg()[0]:.2f} at end")
        for c in ("stage", "s", "x plain EPANET"):
            tab.add_column(c, justify="right" if c != "stage" else "left")
        keys = [k for k in timed[0] if k.endswith("_s")] + ["wall", "cpu"]
        for k in keys:
            v = med(r.get(k, 0.0) for r in timed)
            tab.add_row(k.removesuffix("_s"), f"{v:.3f}", f"{v / plain:.0f}")
        tab.add_row("in band", f"{timed[0]['in_band']:.4f}", "")
        tab.add_row("controller step median ms", f"{med(r['step_ms'] or 0 for r in timed):.2f}", "")
        con.print(tab)
        loop_s = med(r["closed_loop_s"] for r in prof)
        steps = prof[0]["steps"]
        pt = Table(title=f"{name}: where a control step's time goes (profiled runs, median of "
                         f"{args.repeat}; ms per step over {steps} steps)")
        for c in ("part", "ms / step", "share of loop", "x plain EPANET (whole run)"):
            pt.add_column(c, justify="right" if c != "part" else "left")
        parts = {k[2:]: med(r.get(k, 0.0) for r in prof) for k in prof[0] if k.startswith("t:")}
        asm = parts.get("assembly", 0.0)
        osqp = parts.get("osqp update", 0.0) + parts.get("osqp solve", 0.0)
        plant = parts.get("plant", 0.0)
        rest = loop_s - asm - osqp - plant
        for label, v in (("term assembly (ZoneQP.step_data)", asm),
                         ("OSQP update (refactorisation)", parts.get("osqp update", 0.0)),
                         ("OSQP solve", parts.get("osqp solve", 0.0)),
                         ("rest of the controller (Python)", rest),
                         ("plant (EPANET step, faults, sensors)", plant),
                         ("closed loop", loop_s)):
            pt.add_row(label, f"{v / steps * 1e3:.2f}", f"{v / loop_s:.0%}", f"{v / plain:.0f}")
        con.print(pt)


if __name__ == "__main__":
    sys.exit(main())
