"""Benchmark: identification of every operational state of pipe17_break (its own settings,
those ``dwqc identify`` uses).

    python benchmarks/bench_identify.py [scenario.yaml]
    python benchmarks/bench_identify.py --seed 1 2 3              # the validation's spread
    python benchmarks/bench_identify.py --quality-tolerance 1e-4  # a finer EPANET plant

Prints time per stage and state, the validation numbers per state and node, total wall time
(target < 20 s on 2 cores) and the CPU seconds spent (main process + EPANET workers): on a
shared machine the wall time depends on the others' load, CPU / workers is the load-free
estimate. ``--seed``: identify once per seed (the experiments' and the validation run's random
draws); ``--quality-tolerance``: the scenario's ``quality.tolerance`` (EPANET's segment-merging
tolerance, mg/L; the benchmark .inp has 0.01) set for the experiments and the validation run
alike: how much of the validation error is the model's and how much the plant's resolution.
Not a test."""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import sys
import time
from pathlib import Path

from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import Quality
from dwqc_cli.identify.artifacts import identify_all
from dwqc_cli.pipeline import identification_settings
from dwqc_cli.plant import read_network

ROOT = Path(__file__).resolve().parent.parent


def _cpu() -> float:
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", type=Path,
                    default=ROOT / "scenarios" / "pipe17_break.yaml")
    ap.add_argument("--seed", type=int, nargs="*", help="identification seeds (default: the "
                    "scenario's)")
    ap.add_argument("--quality-tolerance", type=float, help="EPANET quality tolerance, mg/L")
    a = ap.parse_args()
    loaded = load_scenario(a.scenario)
    if a.quality_tolerance is not None:
        sc = loaded.scenario
        q = (sc.quality or Quality()).model_copy(update={"tolerance": a.quality_tolerance})
        loaded = dataclasses.replace(loaded, scenario=sc.model_copy(update={"quality": q}))
    net = read_network(loaded.scenario.network)
    base = identification_settings(loaded.scenario)
    for seed in a.seed or [base.seed]:
        print(f"\n== seed {seed}, EPANET quality tolerance "
              f"{getattr(loaded.scenario.quality, 'tolerance', None) or 'of the .inp'} mg/L")
        _one(loaded, net, dataclasses.replace(base, seed=seed))


def _one(loaded, net, settings) -> None:
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), _cpu()
    results, wall = identify_all(loaded, net, settings)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    print(f"{'state':10s} {'struct s':>8s} {'exper s':>8s} {'estim s':>8s} {'calib s':>8s} "
          f"{'total s':>8s} {'RMSE':>7s} {'max|e|':>7s} {'inside':>7s} {'width':>7s}")
    for r in results:
        t, f = r.timings, r.fit
        print(f"{r.model.state:10s} {t['structure_s']:8.2f} {t['experiments_s']:8.2f} "
              f"{t['estimation_s']:8.2f} {t.get('calibration_s', 0):8.2f} {t['total_s']:8.2f} "
              f"{f['validation_rmse_mg_L']:7.4f} {f['validation_max_abs_mg_L']:7.4f} "
              f"{f['validation_inside_bounds_fraction']:7.3f} {f['mean_interval_width_mg_L']:7.4f}")
    print("\nper node: RMSE / max|e| / inside / mean width (mg/L)")
    for r in results:
        print(f"{r.model.state}:")
        for n, d in r.fit["nodes"].items():
            flag = "" if (d["validation_rmse_mg_L"] <= 0.005 and d["validation_max_abs_mg_L"]
                          <= 0.015 and d["validation_inside_bounds_fraction"] >= 0.99) else "  <- miss"
            print(f"  {n:>4s} {d['validation_rmse_mg_L']:.4f} {d['validation_max_abs_mg_L']:.4f} "
                  f"{d['validation_inside_bounds_fraction']:.3f} {d['mean_interval_width_mg_L']:.4f}{flag}")
        ic = r.fit["impact_coefficients"].get("5->13")
        if ic:
            print(f"  5->13 hour [10, 11]: nominal {ic['nominal_min']:.3f}-{ic['nominal_max']:.3f}")
        nn = r.fit.get("node_to_node", {}).get("9->12")
        if nn and nn.get("linked"):
            print(f"  9->12 node-to-node hour [10, 11]: nominal mean {nn['nominal_mean']:.3f} "
                  f"({nn['nominal_min']:.3f}-{nn['nominal_max']:.3f}), sources {nn['sources']}")
    print(f"\ntotal wall {wall:.2f} s (target < 20 s), CPU {cpu:.1f} s "
          f"(CPU / 2 cores = {cpu / 2:.1f} s), load average at start {load0:.1f}")


if __name__ == "__main__":
    main()
