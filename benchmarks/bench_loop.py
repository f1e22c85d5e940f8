"""Closed-loop overhead: the 48 h benchmark with `controller: none` against a plain EPANET run.

    python benchmarks/bench_loop.py [--repeat 5]

Both run in this process, alternating, and the table shows medians and the ratio
(target: dwqc loop <= 3x plain EPANET). "dwqc simulate" adds writing the run directory
(Parquet time series, KPIs, manifest; no report)."""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.control import build_controller
from dwqc_cli.plant import plain_epanet_run_seconds, read_network
from dwqc_cli.simulate import run_closed_loop

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "baseline.yaml"))
    args = ap.parse_args()
    loaded = load_scenario(args.scenario)
    sc = loaded.scenario
    net = read_network(sc.network)
    plain, loop, full = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat + 1):
            p = plain_epanet_run_seconds(net.path)
            t0 = time.perf_counter()
            run_closed_loop(sc, net, build_controller(sc, net))
            lp = time.perf_counter() - t0
            t0 = time.perf_counter()
            api.simulate(loaded, Path(tmp) / "run", report=False)
            fl = time.perf_counter() - t0
            if i:  # first round warms caches
                plain.append(p), loop.append(lp), full.append(fl)
    med = statistics.median
    t = Table(title=f"closed loop vs plain EPANET — {sc.name}, {sc.time.duration / 3600:g} h, "
                    f"median of {args.repeat}")
    t.add_column("what")
    t.add_column("wall ms", justify="right")
    t.add_column("ratio to plain EPANET", justify="right")
    t.add_row("plain EPANET (runH/runQ/nextH/nextQ)", f"{med(plain) * 1e3:.1f}", "1.00")
    t.add_row("dwqc closed loop (controller none)", f"{med(loop) * 1e3:.1f}",
              f"{med(loop) / med(plain):.2f}  (target <= 3)")
    t.add_row("dwqc simulate incl. writing the run dir", f"{med(full) * 1e3:.1f}",
              f"{med(full) / med(plain):.2f}")
    Console().print(t)


if __name__ == "__main__":
    main()
