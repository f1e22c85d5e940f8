"""A pipe break's cost on the whole chain, as a user meets it: ``dwqc scenario new`` then a
cold ``dwqc simulate --no-report`` of the generated scenario, fault-free, against the same
scenario with its own commented break template switched on (issue 23: <= 1.3x).

    python benchmarks/bench_break_chain.py                   # Net3, 4 boosters / 10 monitored
    python benchmarks/bench_break_chain.py --network BWSN_Network_1 --repeat 3

Each run is in a fresh temporary directory (every cache cold); the two kinds alternate so a
change of load hits both. Prints one row per run and the ratio; run it on an idle machine (the
load average is printed with each row).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_any_network import SIZES, network_inp  # noqa: E402


def _break_on(path: Path) -> bool:
    """Uncomment the scenario's break template; False when it has none."""
    text = path.read_text(encoding="utf-8")
    new = text.replace("# faults:\n#   - {id", "faults:\n  - {id", 1)
    if new == text:
        return False
    path.write_text(new, encoding="utf-8")
    return True


def chain(inp: Path, k: int, m: int, faulted: bool) -> float:
    """Wall seconds of ``scenario new`` + cold ``simulate --no-report`` in a fresh directory."""
    with tempfile.TemporaryDirectory(prefix="dwqc-chain-") as d:
        scen = Path(d) / "s.yaml"
        t0 = time.perf_counter()
        subprocess.run(["dwqc", "scenario", "new", "--inp", str(inp), "--boosters", str(k),
                        "--monitored", str(m), "--out", str(scen)], check=True,
                       capture_output=True, cwd=d)
        if faulted and not _break_on(scen):
            raise SystemExit(f"{inp.name}: the generated scenario has no break template")
        subprocess.run(["dwqc", "simulate", "-s", str(scen), "--out", str(Path(d) / "run"),
                        "--no-report", "--quiet"], check=True, capture_output=True, cwd=d)
        return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--network", default="Net3", choices=list(SIZES))
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    k, m = SIZES[a.network]
    inp = network_inp(a.network)
    rows = {False: [], True: []}
    print(f"{a.network} ({k}/{m}), {os.cpu_count()} cores")
    print("| run | kind | wall s | load average |\n|---:|---|---:|---|")
    for r in range(a.repeat):
        for faulted in (False, True):
            s = chain(inp, k, m, faulted)
            rows[faulted].append(s)
            load = " ".join(f"{x:.2f}" for x in os.getloadavg())
            print(f"| {r + 1} | {'4 h break' if faulted else 'fault-free'} | {s:.2f} | {load} |",
                  flush=True)
    pairs = [b / f for f, b in zip(rows[False], rows[True])]
    print(f"break / fault-free: {min(pairs):.2f}-{max(pairs):.2f}x (issue 23: <= 1.3x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
