"""One batch run, as a Dask worker executes it: simulate, then record the run's summary row.

A run's row (``OUT/rows/<run_id>.json``, written atomically after its run directory is complete)
is the batch's proof of completion: a re-run of the batch skips a run whose row says ``ok`` with
the same input hash and whose run directory has its ``manifest.json``. A failed run's row holds
its one-line error; it never raises, so one failure does not stop the batch.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import socket
import time
import traceback
from pathlib import Path
from typing import Any

from dwqc_cli.batch.expand import RunSpec
from dwqc_cli.errors import DwqcError
from dwqc_cli.io.jsonsafe import strict_json
from dwqc_cli.io.oserrors import as_dwqc_error
from dwqc_cli.io.safefile import read_capped
from dwqc_cli.results.rundir import atomic_write_text

ROWS = "rows"
RUNS = "runs"


def run_dir(out: str | Path, spec: RunSpec) -> Path:
    return Path(out) / RUNS / spec.run_id


def row_path(out: str | Path, spec: RunSpec) -> Path:
    return Path(out) / ROWS / f"{spec.run_id}.json"


def kpi_columns(kpis: dict[str, Any]) -> dict[str, Any]:
    """The scalar KPIs of one run, as summary columns (shares 0..1, mg/L, kg, ms)."""
    solver = kpis.get("solver") or {}
    mins = [v.get("min") for v in (kpis.get("chlorine_mg_L") or {}).values()
            if v.get("min") is not None]
    ch = kpis.get("challenge_metrics") or {}
    switching = sum(len(v) for k, v in kpis.items() if "switch" in k and isinstance(v, list))
    const = kpis.get("constant_dosing") or {}
    return {
        "in_band_fraction_overall": kpis.get("in_band_fraction_overall"),
        # the constant-dosing yardstick on the same plant (None where the run has none)
        "constant_in_band_fraction_overall": const.get("in_band_fraction_overall"),
        "constant_chlorine_injected_kg": const.get("chlorine_injected_kg"),
        "tightened_band_fraction_overall": kpis.get("tightened_band_fraction_overall"),
        "chlorine_min_mg_L": min(mins) if mins else None,
        "chlorine_injected_kg": kpis.get("chlorine_injected_kg"),
        "max_injection_step_mg_L": kpis.get("max_injection_step_mg_L"),
        "max_injection_step_in_window_mg_L": kpis.get("max_injection_step_in_window_mg_L"),
        "steps_in_window": kpis.get("steps_in_window"),
        "fault_events": len(kpis.get("fault_events") or []),
        "switching_events": switching,
        "plant_warnings": kpis.get("plant_warnings"),
        "solver_median_ms": solver.get("median_ms"),
        "solver_p95_ms": solver.get("p95_ms"),
        "solver_infeasible_steps": solver.get("infeasible_steps"),
        "solver_mean_iterations": solver.get("mean_iterations"),
        "challenge_cost_injection_sum": ch.get("cost_injection_sum"),
        "challenge_smoothness_mg_L": ch.get("smoothness_mg_L_per_step"),
        "challenge_bound_violation_mg_L": ch.get("bound_violation_mg_L"),
        "challenge_fairness_mg_L": ch.get("fairness_mg_L"),
        "gap_to_clairvoyant": (kpis.get("gap_to_clairvoyant") or {}).get("gap"),
    }


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def base_row(spec: RunSpec, out: str | Path) -> dict[str, Any]:
    return {"run_id": spec.run_id, "scenario": spec.scenario_name,
            "scenario_file": spec.scenario_file, "params": spec.params,
            "mc_index": spec.mc_index, "seed": spec.seed, "input_hash": spec.input_hash,
            "run_dir": str(run_dir(out, spec))}


def execute_run(spec: RunSpec, out: str, report: bool | None = None) -> dict[str, Any]:
    """Run ``spec`` into ``OUT/runs/<run_id>``; write and return its summary row."""
    from dwqc_cli import pipeline

    started = _now()
    t0 = time.perf_counter()
    row = base_row(spec, out)
    row.update(worker=f"{socket.gethostname()}:{os.getpid()}", started_at=started)
    try:
        result, _ = pipeline.simulate(spec.loaded(), run_dir(out, spec), report=report)
        row.update(status="ok", error=None, **kpi_columns(result.kpis))
    except DwqcError as exc:
        row.update(status="failed", error=exc.one_line())
    except Exception as exc:  # noqa: BLE001 - recorded, never fatal to the batch
        known = as_dwqc_error(exc)
        if known is not None:        # disk full, out of memory, ...: its one line
            row.update(status="failed", error=known.one_line())
            return _finish(row, out, spec, t0)
        tb = traceback.format_exc(limit=6).strip().splitlines()
        error = f"{type(exc).__name__}: {exc}"
        if "daemonic processes are not allowed to have children" in str(exc):
            error += (" (fix: start dask workers as non-daemonic processes: "
                      "DASK_DISTRIBUTED__WORKER__DAEMON=False dask worker ADDRESS)")
        row.update(status="failed", error=error, traceback=tb[-6:])
    return _finish(row, out, spec, t0)


def _finish(row: dict[str, Any], out: str, spec: RunSpec, t0: float) -> dict[str, Any]:
    row.update(wall_s=time.perf_counter() - t0, finished_at=_now())
    atomic_write_text(row_path(out, spec), strict_json(row, indent=1) + "\n")
    return row


def plant_key(spec: RunSpec) -> tuple[str, ...]:
    """The cache entries the run reads (:func:`dwqc_cli.pipeline.plant_cache_key`); () when it
    reads none or its scenario cannot be checked (the run itself then reports why)."""
    from dwqc_cli import pipeline

    try:
        loaded = spec.loaded()
        return pipeline.plant_cache_key(loaded, pipeline.network_of(loaded))
    except Exception:  # noqa: BLE001 - the run reports its own error
        return ()


def warm_up(spec: RunSpec) -> str | None:
    """Fill the cache entries (partition, models) of ``spec``'s plant before the batch fans
    out, so that the runs sharing them (Monte-Carlo seeds of one scenario) do not each identify
    the same models at the same time. Never raises: the error text, else None (a failing
    plant fails its runs with their own one-line errors)."""
    from dwqc_cli import pipeline

    try:
        pipeline.warm_caches(spec.loaded())
    except Exception as exc:  # noqa: BLE001 - recorded by the runs themselves
        return f"{type(exc).__name__}: {exc}"
    return None


def warm_up_specs(specs: list[RunSpec]) -> list[RunSpec]:
    """One spec per distinct plant (:func:`plant_key`) among runs that read cached entries:
    what :func:`warm_up` is run on before the runs."""
    first: dict[tuple[str, ...], RunSpec] = {}
    for s in specs:
        k = plant_key(s)
        if k and k not in first:
            first[k] = s
    return list(first.values())


MAX_ROW_BYTES = 16 << 20
"""Largest row file read back (a row is a few KiB)."""


def read_row(out: str | Path, spec: RunSpec) -> dict[str, Any] | None:
    p = row_path(out, spec)
    try:        # a link, FIFO or device is never opened: not a row (the run is done again)
        return json.loads(read_capped(p, MAX_ROW_BYTES).decode("utf-8"))
    except (OSError, ValueError):
        return None


def is_complete(out: str | Path, spec: RunSpec) -> bool:
    """True when the run finished ``ok`` with these inputs and its directory is whole."""
    row = read_row(out, spec)
    return (row is not None and row.get("status") == "ok"
            and row.get("input_hash") == spec.input_hash
            and (run_dir(out, spec) / "manifest.json").is_file())
