"""Controllers on normal.yaml's plant (the thesis benchmark, eight SETPOINT boosters, thirteen
monitored nodes, no faults) over a common duration (30 h by default, evaluation window 6-30 h):
RFMPC tracking (normal.yaml, the thesis), RFMPC economic (normal_economic.yaml), the
clairvoyant schedule (normal_clairvoyant.yaml, the yardstick), constant dosing
(normal_base.yaml, every booster at 0.3 mg/L) and PI (normal_pi.yaml). Prints one row per
controller: in band, chlorine injected (kg), the four IJCAI-25 challenge metrics and the gap to
the clairvoyant's in-band share, as a rich table and as Markdown for the README.

    python benchmarks/bench_objectives.py [--duration 30h] [--markdown]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from dwqc_cli import api

ROOT = Path(__file__).resolve().parent.parent
CASES = [("RFMPC tracking (thesis)", "normal.yaml"),
         ("RFMPC economic", "normal_economic.yaml"),
         ("clairvoyant (yardstick)", "normal_clairvoyant.yaml"),
         ("constant 0.3 mg/L", "normal_base.yaml"),
         ("PI", "normal_pi.yaml")]
COLUMNS = ["controller", "in band", "chlorine kg", "cost (sum of u)", "smoothness mg/L",
           "violation mg/L", "fairness mg/L", "gap to clairvoyant", "wall s"]


def measure(duration: str) -> list[list[str]]:
    rows, yard = [], None
    runs = []
    for label, name in CASES:
        t = time.perf_counter()
        res = api.run(ROOT / "scenarios" / name, overrides={"time.duration": duration},
                      baseline=False)
        runs.append((label, res.kpis, time.perf_counter() - t))
        if res.kpis["controller"] == "clairvoyant":
            yard = res.kpis["in_band_fraction_overall"]
    for label, k, wall in runs:
        c = k["challenge_metrics"]
        rows.append([label, f"{k['in_band_fraction_overall'] * 100:.2f} %",
                     f"{k['chlorine_injected_kg']:.2f}", f"{c['cost_injection_sum']:.0f}",
                     f"{c['smoothness_mg_L_per_step']:.4f}", f"{c['bound_violation_mg_L']:.5f}",
                     f"{c['fairness_mg_L']:.5f}",
                     f"{(yard - k['in_band_fraction_overall']) * 100:.2f} pp" if yard is not None
                     else "-", f"{wall:.0f}"])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", default="30h")
    ap.add_argument("--markdown", action="store_true", help="also print a Markdown table")
    a = ap.parse_args()
    rows = measure(a.duration)
    t = Table(title=f"normal.yaml's plant, {a.duration} (window 6 h - end)")
    for c in COLUMNS:
        t.add_column(c, justify="left" if c == "controller" else "right")
    for r in rows:
        t.add_row(*r)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t.caption = f"{os.cpu_count()} cores, load average {load:.1f}"
    Console().print(t)
    if a.markdown:
        print("| " + " | ".join(COLUMNS) + " |")
        print("|" + "|".join("---" if i == 0 else "---:" for i in range(len(COLUMNS))) + "|")
        for r in rows:
            print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
