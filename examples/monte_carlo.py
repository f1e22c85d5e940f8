"""A Monte-Carlo batch and what it means: RFMPC against constant dosing on the benchmark plant
when demand and chlorine decay are not what the models assume (N samples each on Dask), then
summary.parquet read with pandas, plotted, and read out in words.

Each sample draws every junction's demand and every pipe's decay coefficients anew (dwqc's
Monte-Carlo defaults, ``dwqc_cli.batch.expand.MC_DEFAULTS``); the controller's models stay those
of the nominal plant, so the spread over the samples is how much the result depends on what
the utility does not know. The worst sample is what a controller can be counted on for.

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
# constant dosing (every booster at 0.3 mg/L) and RFMPC (thesis settings) on the same plant
SCENARIOS = [ROOT / "scenarios" / "normal_base.yaml", ROOT / "scenarios" / "normal.yaml"]
LABELS = {"normal_base": "constant dosing", "normal": "RFMPC"}


def _meaning(ok: pd.DataFrame, samples: int) -> str:
    """The batch in words: each controller's worst and mean sample, and what that says."""
    by = {n: d for n, d in ok.groupby("scenario")}
    lines = []
    for name, d in by.items():
        share = 100 * d["in_band_fraction_overall"]
        lines.append(f"{LABELS.get(name, name)}: in band {share.mean():.2f} % on average over "
                     f"{len(d)} samples, {share.min():.2f} % in the worst; chlorine "
                     f"{d['chlorine_injected_kg'].mean():.2f} kg on average")
    if {"normal", "normal_base"} <= set(by):
        mpc, const = by["normal"], by["normal_base"]
        worst_mpc = mpc["in_band_fraction_overall"].min()
        worst_const = const["in_band_fraction_overall"].min()
        better = (mpc.set_index("mc_index")["in_band_fraction_overall"]
                  >= const.set_index("mc_index")["in_band_fraction_overall"] - 1e-9)
        extra = mpc["chlorine_injected_kg"].mean() / max(const["chlorine_injected_kg"].mean(),
                                                          1e-12) - 1
        lines.append(
            f"What it means: with demand and decay off the models, RFMPC keeps the monitored "
            f"nodes in band at least {100 * worst_mpc:.2f} % of the time in every sample "
            f"(constant dosing: {100 * worst_const:.2f} %), and does at least as well as "
            f"constant dosing in {int(better.sum())} of {len(better)} samples, using "
            f"{100 * extra:+.0f} % chlorine. The feedback absorbs what the models get wrong; "
            f"the extra chlorine buys the safety margin inside the band (see the README's FAQ). "
            f"{samples} samples give a rough picture: use 20 or more before relying on a worst "
            f"case.")
    return "\n".join(lines)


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

    print(_meaning(ok, args.samples))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for k, (name, d) in enumerate(ok.groupby("scenario")):
        ax.scatter(100 * d["in_band_fraction_overall"], [k] * len(d), s=40, alpha=0.7)
    ax.set_yticks(range(ok["scenario"].nunique()),
                  [LABELS.get(n, n) for n in sorted(ok["scenario"].unique())])
    ax.set_xlabel(f"in band, % of 1-{h} ({args.samples} demand/decay samples each)")
    ax.set_ylim(-0.7, ok["scenario"].nunique() - 0.3)
    fig.tight_layout()
    path = out / "monte_carlo_in_band.png"
    fig.savefig(path, dpi=100)
    print(f"summary in {res.summary_path}, plot in {path}")
    return path


if __name__ == "__main__":
    main()
