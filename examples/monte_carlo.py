"""A Monte-Carlo batch and its summary: the benchmark plant with demand and decay uncertainty
(N samples on Dask), then summary.parquet read with pandas and plotted.

    python examples/monte_carlo.py [--out DIR] [--samples N] [--hours H] [--workers W]

The batch directory (summary.parquet, runs/<run_id>/, rows/) and the plot go to DIR (default:
a new temporary directory, printed at the end). Re-running with the same DIR resumes: runs
already complete with the same inputs are skipped.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from dwqc_cli import api  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = [ROOT / "scenarios" / "normal_base.yaml", ROOT / "scenarios" / "normal_pi.yaml"]


def main() -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="batch directory")
    ap.add_argument("--samples", type=int, default=4, help="Monte-Carlo samples per scenario")
    ap.add_argument("--hours", type=float, default=6.0, help="simulated hours per run")
    ap.add_argument("--workers", type=int, default=2, help="Dask worker processes")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="dwqc-monte-carlo-"))

    h = f"{args.hours:g}h"
    # the same as: dwqc batch FILES --grid time.duration=6h ... --monte-carlo 4 --seed 0
    res = api.batch([str(s) for s in SCENARIOS], out / "batch",
                    grid=[f"time.duration={h}", "evaluation.start=1h", f"evaluation.end={h}"],
                    monte_carlo=args.samples, seed=0, workers=args.workers, report=False)
    print(f"{res.total} runs: {res.ran} ran ({res.failed} failed), {res.skipped} complete before")

    df = pd.read_parquet(res.summary_path)           # one row per run
    ok = df[df["status"] == "ok"]
    table = (ok.groupby("scenario")[["in_band_fraction_overall", "chlorine_min_mg_L",
                                     "chlorine_injected_kg"]]
             .agg(["mean", "min", "max"]).round(3))
    print(table.to_string())

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for k, (name, d) in enumerate(ok.groupby("scenario")):
        ax.scatter(100 * d["in_band_fraction_overall"], [k] * len(d), s=40, alpha=0.7)
    ax.set_yticks(range(ok["scenario"].nunique()), sorted(ok["scenario"].unique()))
    ax.set_xlabel(f"in band, % of 1-{h} ({args.samples} demand/decay samples each)")
    ax.set_ylim(-0.7, ok["scenario"].nunique() - 0.3)
    fig.tight_layout()
    path = out / "monte_carlo_in_band.png"
    fig.savefig(path, dpi=100)
    print(f"summary in {res.summary_path}, plot in {path}")
    return path


if __name__ == "__main__":
    main()
