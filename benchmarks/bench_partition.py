"""Benchmark of `partition` (path kernel + controllability for every state) — prints a table.

    python benchmarks/bench_partition.py [--grid N ...] [--skip-grid] [--method auto|reach|kernel]

Cases: the thesis benchmark (all states of pipe17_break, 48 h), Net3 (24 h) and synthetic
N x N looped grids (default 30 x 30 ~ L-Town size and 100 x 100 = 10,000 junctions; 24 h, 4
corner reservoirs, 2 tanks, 10 boosters, 100 monitored nodes, chlorine in the generated .inp).
Targets (issue 3): < 1 s, < 3 s, < 60 s and < 4 GB. Each case runs in a fresh process so its
peak memory (ru_maxrss) is its own; "total s" is hydraulics + partition wall time (scenario
loading excluded), "cpu s" the process CPU time over the same span — on a shared machine the
wall time is noisy and "cpu s" is the steadier figure.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def grid_inp(n: int, path: Path, tanks: bool = True) -> None:
    """N x N junction grid, 4 corner reservoirs (chlorine 0.3 mg/L), 8-12 in pipes of 300 ft
    (every 10th row/column 12 in), 1 GPM base demand per junction on a 24 h pattern, chlorine
    decay (bulk -0.5/day, wall -1 ft/day); ``tanks`` adds two 60 ft tanks at a third and two
    thirds of the diagonal (they fill at night and drain by day, so flows change every step)."""
    lines = ["[JUNCTIONS]"]
    jid = lambda i, j: f"J{i}_{j}"  # noqa: E731
    for i in range(n):
        for j in range(n):
            lines.append(f"{jid(i, j)} 0 {2.0 + (i * 7 + j * 13) % 5} 1")
    lines += ["[RESERVOIRS]", "R1 160", "R2 160", "R3 155", "R4 155"]
    tank_at = [(n // 3, n // 3), (2 * n // 3, 2 * n // 3)] if tanks and n >= 6 else []
    if tank_at:
        lines += ["[TANKS]"] + [f"T{k + 1} 120 15 0 35 60 0" for k in range(len(tank_at))]
    lines += ["[PIPES]"]
    k = 0
    for i in range(n):
        for j in range(n):
            for di, dj in ((0, 1), (1, 0)):
                a, b = i + di, j + dj
                if a < n and b < n:
                    d = 12 if (i % 10 == 0 or j % 10 == 0) else 8
                    lines.append(f"P{k} {jid(i, j)} {jid(a, b)} 300 {d} 110 0 Open")
                    k += 1
    for r, (i, j) in zip(("R1", "R2", "R3", "R4"), ((0, 0), (0, n - 1), (n - 1, 0), (n - 1, n - 1))):
        lines.append(f"P{r} {r} {jid(i, j)} 100 36 130 0 Open")
    for k, (i, j) in enumerate(tank_at):
        lines.append(f"PT{k + 1} T{k + 1} {jid(i, j)} 200 16 130 0 Open")
    lines += ["[PATTERNS]", "1 0.7 0.6 0.6 0.7 0.9 1.1 1.3 1.3 1.2 1.1 1.0 1.0",
              "1 1.0 1.0 1.0 1.1 1.2 1.3 1.3 1.2 1.0 0.9 0.8 0.7",
              "[TIMES]", "Duration 24:00", "Hydraulic Timestep 1:00", "Quality Timestep 0:05",
              "Pattern Timestep 1:00", "Report Timestep 1:00",
              "[REACTIONS]", "Order Bulk 1", "Order Wall 1", "Global Bulk -0.5", "Global Wall -1",
              "[OPTIONS]", "Units GPM", "Headloss H-W", "Quality Chlorine mg/L",
              "[QUALITY]"] + [f"R{q} 0.3" for q in range(1, 5)] + \
             [f"T{k + 1} 0.3" for k in range(len(tank_at))] + ["[COORDINATES]"]
    for i in range(n):
        for j in range(n):
            lines.append(f"{jid(i, j)} {j * 300} {i * 300}")
    lines += ["R1 -300 -300", f"R2 {n * 300} -300", f"R3 -300 {n * 300}",
              f"R4 {n * 300} {n * 300}"]
    lines += [f"T{k + 1} {j * 300 + 150} {i * 300 + 150}" for k, (i, j) in enumerate(tank_at)]
    lines += ["[END]"]
    path.write_text("\n".join(lines) + "\n")


def grid_scenario(n: int, d: Path, tanks: bool = True) -> Path:
    inp = d / f"grid{n}.inp"
    grid_inp(n, inp, tanks=tanks)
    step = max(1, n // 4)
    boosters = [f"J{i}_{j}" for i in range(step // 2, n, step) for j in range(step // 2, n, step)][:10]
    mstep = max(1, n // 10)
    monitored = [f"J{i}_{j}" for i in range(mstep // 2, n, mstep)
                 for j in range(mstep // 2, n, mstep)][:100]
    sc = d / f"grid{n}.yaml"
    sc.write_text(textwrap.dedent(f"""\
        network: {inp}
        time: {{duration: 24h, control_step: 5 min}}
        band: [0.2, 0.4]
        boosters: [{', '.join(boosters)}]
        monitored: [{', '.join(monitored)}]
        evaluation: {{start: 4h, end: 24h}}
        """))
    return sc


CHILD = """
import json, resource, sys, time
t0 = time.perf_counter()
method = sys.argv[2]
from dwqc_cli.config import load_scenario
from dwqc_cli.hydraulics import operational_states
from dwqc_cli.partition import partition
from dwqc_cli.plant import read_network
loaded = load_scenario(sys.argv[1]); net = read_network(loaded.scenario.network)
t1 = time.perf_counter(); c1 = time.process_time()
states = operational_states(loaded, net)
t2 = time.perf_counter()
res = partition(loaded, net, states=states, method=method)
t3 = time.perf_counter(); c3 = time.process_time()
print(json.dumps({"nodes": net.n_nodes, "links": net.n_links, "states": len(states),
                  "hydraulics_s": t2 - t1, "partition_s": t3 - t2, "total_s": t3 - t1,
                  "cpu_s": c3 - c1,
                  "peak_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def run_case(scenario: Path, method: str = "auto") -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(scenario), method],
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr else "failed"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, nargs="*", default=[30, 100],
                    help="grid sides (N x N junctions); default 30 (L-Town size) and 100")
    ap.add_argument("--skip-grid", action="store_true")
    ap.add_argument("--method", default="auto", choices=["auto", "reach", "kernel"],
                    help="partition route (auto = reach)")
    ap.add_argument("--no-tanks", action="store_true", help="grids without the two tanks")
    args = ap.parse_args()
    cases = [("benchmark, pipe17_break (2 states, 48 h)", ROOT / "scenarios/pipe17_break.yaml",
              1.0),
             ("Net3 (24 h)", ROOT / "scenarios/net3.yaml", 3.0)]
    tmp = tempfile.TemporaryDirectory()
    if not args.skip_grid:
        for n in args.grid:
            cases.append((f"grid {n}x{n} (24 h)",
                          grid_scenario(n, Path(tmp.name), tanks=not args.no_tanks),
                          60.0 if n >= 100 else None))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"partition route: {args.method}; {os.cpu_count()} cores, load average {load:.1f} "
          "(wall times on a loaded machine exceed cpu s)")
    print(f"{'case':42} {'nodes':>6} {'states':>6} {'hydr s':>7} {'part s':>7} {'total s':>8} "
          f"{'cpu s':>7} {'target s':>8} {'peak MB':>8}")
    for name, sc, target in cases:
        r = run_case(sc, args.method)
        if "error" in r:
            print(f"{name:42} ERROR {r['error']}")
            continue
        ok = "" if target is None else ("ok" if r["total_s"] < target else "SLOW")
        tg = "-" if target is None else f"{target:.0f}"
        print(f"{name:42} {r['nodes']:6d} {r['states']:6d} {r['hydraulics_s']:7.2f} "
              f"{r['partition_s']:7.2f} {r['total_s']:8.2f} {r['cpu_s']:7.2f} {tg:>8} "
              f"{r['peak_MB']:8.0f} {ok}", flush=True)
    tmp.cleanup()


if __name__ == "__main__":
    main()
