"""Results: the run directory (written atomically), tidy tables and KPIs."""

from dwqc_cli.results.kpis import compute_kpis
from dwqc_cli.results.rundir import RunDirectory, atomic_write_bytes, atomic_write_text
from dwqc_cli.results.tables import timeseries_frame

__all__ = ["RunDirectory", "atomic_write_bytes", "atomic_write_text", "compute_kpis",
           "timeseries_frame"]
