"""Batch runs: scenarios x grid x Monte-Carlo samples, executed on Dask, resumable.

    specs = expand(files, parse_grid(["time.duration=6h"]), monte_carlo=4, seed=0)
    result = run_batch(specs, "runs/batch", workers=2)   # -> summary.parquet
"""

from dwqc_cli.batch.execute import execute_run, is_complete
from dwqc_cli.batch.expand import MC_DEFAULTS, BatchError, GridAxis, RunSpec, expand, mc_seed, parse_grid
from dwqc_cli.batch.runner import BatchResult, run_batch, summary_frame

__all__ = ["MC_DEFAULTS", "BatchError", "BatchResult", "GridAxis", "RunSpec", "execute_run",
           "expand", "is_complete", "mc_seed", "parse_grid", "run_batch", "summary_frame"]
