"""A run's measurements as a SCADA export: what ``dwqc advise`` would have read at each step.

:func:`readings_of_run` turns a run directory's ``timeseries.parquet`` into measurement rows
(time, element, quantity, value, unit): at every control time the monitored nodes' chlorine
as the controller read it (sensor faults and noise included), the chlorine at the boosters and
every link's flow. Fed step by step to :class:`~dwqc_cli.operation.Advisor`, they give the
run's set-points again (``tests/test_advise.py``; ``examples/advise_replay.py``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd


def readings_of_run(run_dir: str | Path | None = None, *, timeseries: pd.DataFrame | None = None,
                    flow_units: str = "", epoch: str | pd.Timestamp | None = None
                    ) -> pd.DataFrame:
    """Measurement rows of a run (its directory, or its tidy ``timeseries`` frame).

    Parameters
    ----------
    run_dir : path, optional
        A run directory (``timeseries.parquet``; flow units from its metadata).
    timeseries : DataFrame, optional
        The tidy frame instead (``RunResults.timeseries`` / the parquet file).
    flow_units : str
        The flow unit to write (default the run's).
    epoch : clock time, optional
        Write ISO clock times counted from ``epoch``; default seconds since the start.

    Returns
    -------
    DataFrame
        Columns time, element, quantity, value, unit; sorted by time.
    """
    if timeseries is None:
        from dwqc_cli.results.tables import read_parquet_metadata
        path = Path(run_dir) / "timeseries.parquet"
        timeseries = pd.read_parquet(path)
        flow_units = flow_units or read_parquet_metadata(path)["units"].get("flow", "")
    ts = timeseries
    var = ts["variable"].astype(str)
    role = ts["role"].astype(str)
    etype = ts["element_type"].astype(str)
    parts = [
        (ts[(var == "chlorine_measured_mg_L")], "chlorine", "mg/L"),
        (ts[(var == "chlorine_mg_L") & (role == "booster")], "chlorine", "mg/L"),
        (ts[(var == "flow") & (etype == "link")], "flow", flow_units),
    ]
    frames = []
    for d, q, unit in parts:
        frames.append(pd.DataFrame({"time_s": d["time_s"].to_numpy(float),
                                    "element": d["element"].astype(str).to_numpy(),
                                    "quantity": q, "value": d["value"].to_numpy(float),
                                    "unit": unit}))
    out = pd.concat(frames, ignore_index=True).sort_values("time_s", kind="stable")
    if epoch is not None:
        e = pd.Timestamp(epoch)
        out["time"] = [(e + pd.Timedelta(seconds=float(t))).isoformat() for t in out["time_s"]]
    else:
        out["time"] = out["time_s"]
    return out[["time", "time_s", "element", "quantity", "value", "unit"]].reset_index(drop=True)


def batches(readings: pd.DataFrame) -> list[tuple[float, pd.DataFrame]]:
    """(time s, that time's rows) per control time of :func:`readings_of_run`'s frame."""
    t = readings["time_s"].to_numpy(float)
    return [(float(v), readings[t == v].drop(columns="time_s")) for v in np.unique(t)]
