"""The pipe-17 story through the library API: the thesis benchmark's pipe 17 breaks at 10:00
and is repaired at 12:00; the distributed controller switches the zones it cuts off to their
disturbed-state controllers and back. Compare the chlorine at nodes 9 and 12 (fed through
pipe 17) with and without control, and save a plot.

    python examples/pipe17_story.py [--out DIR] [--hours H]

Runs in memory (``dwqc.run`` writes nothing); the plot goes to DIR (default: a new temporary
directory, printed at the end).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import dwqc_cli as dwqc  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "pipe17_break.yaml"


def main() -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="directory for the plot")
    ap.add_argument("--hours", type=float, default=16.0, help="simulated hours (48 in the thesis)")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="dwqc-pipe17-"))
    out.mkdir(parents=True, exist_ok=True)

    h = f"{args.hours:g}h"
    res = dwqc.run(SCENARIO, overrides={"time.duration": h, "evaluation.end": h})
    k = res.kpis
    base = res.baseline                      # the same plant without control (.inp's sources)
    print(f"in band: {100 * k['in_band_fraction_overall']:.1f} % of "
          f"{k['evaluation_window_h'][0]:g}-{k['evaluation_window_h'][1]:g} h "
          f"(tightened band {100 * k['tightened_band_fraction_overall']:.1f} %)")
    for e in k.get("switching_events", []):
        if e.get("event") == "switch":
            print(f"  {e['time_h']:5.2f} h  zone {e['zone']}: {e['from']} -> {e['to']} "
                  f"({e['switching']})")

    chlorine = res.node["chlorine_mg_L"]     # wide: index time (Timedelta), a column per node id
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for ax, node in zip(axes, ("9", "12")):
        lo, hi = k["band_mg_L"][node]
        ax.axhspan(lo, hi, color="tab:green", alpha=0.12, label="band")
        ax.axvspan(10, 12, color="tab:red", alpha=0.15, label="pipe 17 broken")
        ax.plot(base.monitored.index.total_seconds() / 3600, base.monitored[node],
                color="grey", label="uncontrolled")
        ax.plot(chlorine.index.total_seconds() / 3600, chlorine[node], color="tab:blue",
                label="DSSRFMPC")
        ax.set_ylabel(f"node {node}, mg/L")
        ax.set_ylim(0.15, 0.45)
    axes[0].legend(ncol=4, fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (h)")
    axes[-1].set_xticks(range(0, int(args.hours) + 1, 2))
    fig.tight_layout()
    path = out / "pipe17_nodes_9_12.png"
    fig.savefig(path, dpi=100)
    print(f"plot in {path}")
    return path


if __name__ == "__main__":
    main()
