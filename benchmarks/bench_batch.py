"""Batch speed-up: the same N Monte-Carlo runs with 1 worker, then 2 (or --workers ...).

    python benchmarks/bench_batch.py                      # 8 runs of scenarios/normal.yaml
    python benchmarks/bench_batch.py --runs 8 --workers 1 2 4 --no-report
    python benchmarks/bench_batch.py --scenario scenarios/pipe17_break.yaml --grid time.duration=24h

Each worker count runs the whole batch from scratch in a fresh directory (no resume), through
the same path as ``dwqc batch`` (LocalCluster of worker processes, one thread each). "wall"
is the user's time from start to summary.parquet, cluster start included; "work" is the sum
of the runs' own wall times. Speed-up = wall(1 worker) / wall(N workers). Prints a table.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from dwqc_cli import api  # noqa: E402


def run_once(scenario: Path, runs: int, workers: int, grid: list[str], report: bool,
             seed: int) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"dwqc-bench-batch-w{workers}-"))
    try:
        t0 = time.perf_counter()
        res = api.batch([str(scenario)], out, grid=grid, monte_carlo=runs, seed=seed,
                        workers=workers, report=report)
        wall = time.perf_counter() - t0
        df = res.summary
        if res.failed:
            raise SystemExit(f"{res.failed} run(s) failed: {df.loc[df.status != 'ok', 'error'].iloc[0]}")
        return {"workers": workers, "wall_s": wall, "work_s": float(df["wall_s"].sum()),
                "runs": len(df), "distinct_workers": df["worker"].nunique()}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "normal.yaml")
    ap.add_argument("--runs", type=int, default=8, help="Monte-Carlo runs per batch (8)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--grid", action="append", default=[], help="as dwqc batch --grid")
    ap.add_argument("--no-report", action="store_true", help="skip each run's report.html")
    ap.add_argument("--repeat", type=int, default=1, help="take the best of R batches per count")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    workers = sorted(set(a.workers))
    if 1 not in workers:
        workers = [1, *workers]
    results = []
    for w in workers:
        best = min((run_once(a.scenario, a.runs, w, a.grid, not a.no_report, a.seed)
                    for _ in range(a.repeat)), key=lambda r: r["wall_s"])
        results.append(best)
    base = results[0]["wall_s"]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t = Table(title=f"dwqc batch speed-up: {a.runs} runs of {a.scenario.name}"
                    f"{' ' + ' '.join(a.grid) if a.grid else ''}"
                    f" ({'no reports' if a.no_report else 'with reports'})")
    for c in ("workers", "wall s", "work s", "runs/min", "speed-up", "efficiency", "workers used"):
        t.add_column(c, justify="right")
    for r in results:
        s = base / r["wall_s"]
        t.add_row(str(r["workers"]), f"{r['wall_s']:.2f}", f"{r['work_s']:.2f}",
                  f"{60 * r['runs'] / r['wall_s']:.1f}", f"{s:.2f}x", f"{s / r['workers']:.0%}",
                  str(r["distinct_workers"]))
    t.caption = (f"{platform.node()}: {cores} usable cores, load average {load:.2f} at the end; "
                 f"best of {a.repeat}; wall includes starting the LocalCluster")
    Console().print(t)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
