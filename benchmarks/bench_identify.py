"""Benchmark: identification of every operational state of pipe17_break (default settings).

    python benchmarks/bench_identify.py [scenario.yaml]

Prints time per stage and state, total wall time (target < 20 s on 2 cores) and the validation
numbers. Not a test: timings depend on the machine's load."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from dwqc_cli.config import load_scenario
from dwqc_cli.identify.artifacts import identify_all
from dwqc_cli.identify.pipeline import Settings
from dwqc_cli.plant import read_network

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "scenarios" / "pipe17_break.yaml"
    loaded = load_scenario(path)
    net = read_network(loaded.scenario.network)
    t0 = time.perf_counter()
    results, wall = identify_all(loaded, net, Settings())
    print(f"{'state':10s} {'struct s':>8s} {'exper s':>8s} {'estim s':>8s} {'total s':>8s} "
          f"{'RMSE':>7s} {'max|e|':>7s} {'inside':>7s}")
    for r in results:
        t, f = r.timings, r.fit
        print(f"{r.model.state:10s} {t['structure_s']:8.2f} {t['experiments_s']:8.2f} "
              f"{t['estimation_s']:8.2f} {t['total_s']:8.2f} {f['validation_rmse_mg_L']:7.4f} "
              f"{f['validation_max_abs_mg_L']:7.4f} {f['validation_inside_bounds_fraction']:7.3f}")
    print(f"total wall {time.perf_counter() - t0:.2f} s (target < 20 s)")


if __name__ == "__main__":
    main()
