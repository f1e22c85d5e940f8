"""Run a batch on Dask and write ``summary.parquet``.

By default a :class:`distributed.LocalCluster` of ``workers`` non-daemonic processes (one
thread each) on 127.0.0.1 runs the batch; with ``scheduler="tcp://host:8786"`` an existing Dask
scheduler does, so the same command runs on a real cluster (workers need dwqc installed, the
scenario, .inp and output paths on a shared file system, and non-daemonic worker processes:
``DASK_DISTRIBUTED__WORKER__DAEMON=False dask worker tcp://host:8786 --nthreads 1``, since a
run may start processes of its own).

Layout of ``OUT``::

    OUT/summary.parquet        one row per run (pending rows when interrupted)
    OUT/batch.json             the plan: command, runs and their input hashes
    OUT/runs/<run_id>/         each run's directory (as ``dwqc simulate`` writes it)
    OUT/rows/<run_id>.json     each finished run's row (written last: completion marker)
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import signal
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import pandas as pd

from dwqc_cli.batch.execute import (base_row, execute_run, is_complete, read_row, run_dir,
                                    warm_up, warm_up_specs)
from dwqc_cli.batch.expand import BatchError, RunSpec
from dwqc_cli.io import BATCH_MARKER, check_output_target, is_dwqc_batch
from dwqc_cli.io.atomic import atomic_write_bytes, atomic_write_text
from dwqc_cli.io.lifeline import private_tmpdir, tmpdir_env
from dwqc_cli.io.jsonsafe import strict_json
from dwqc_cli.results.tables import parquet_bytes

SUMMARY = "summary.parquet"
FIRST_COLUMNS = ["run_id", "scenario", "status", "mc_index", "seed", "params"]

# progress(done, total, row): called once with row=None when the plan is known, then per run.
Progress = Callable[[int, int, "dict[str, Any] | None"], None]


@dataclass(frozen=True)
class BatchResult:
    """What a batch did: ``ran`` runs executed now (``failed`` of them failed), ``skipped``
    complete from before; ``summary`` is summary.parquet's content."""

    out: Path
    summary_path: Path
    summary: pd.DataFrame
    total: int
    ran: int
    skipped: int
    failed: int
    wall_s: float
    interrupted: bool = False


def summary_frame(specs: Sequence[RunSpec], out: Path) -> pd.DataFrame:
    """One row per spec: its recorded row when its inputs match, else ``status = pending``."""
    rows = []
    keys = list(dict.fromkeys(k for s in specs for k in s.params))
    for s in specs:
        row = read_row(out, s)
        if row is None or row.get("input_hash") != s.input_hash:
            row = {**base_row(s, out), "status": "pending"}
        row = dict(row)
        row.pop("traceback", None)
        params = row.get("params") or {}
        row["params"] = json.dumps(params, sort_keys=True, default=str)
        for k in keys:
            row[f"param.{k}"] = params.get(k)
        rows.append(row)
    df = pd.DataFrame(rows)
    for c in df.columns:
        if c.startswith("param.") and df[c].map(type).nunique() > 1:
            df[c] = df[c].map(lambda v: None if v is None else str(v))
    for c in ("mc_index", "seed"):
        if c in df.columns:
            df[c] = df[c].astype("Int64")
    order = [c for c in FIRST_COLUMNS if c in df.columns]
    return df[order + [c for c in df.columns if c not in order]]


def write_summary(specs: Sequence[RunSpec], out: Path) -> tuple[Path, pd.DataFrame]:
    df = summary_frame(specs, out)
    path = atomic_write_bytes(out / SUMMARY, parquet_bytes(df, {"runs": len(df)}))
    return path, df


def _plan_json(specs: Sequence[RunSpec], options: dict[str, Any]) -> str:
    return strict_json({"command": sys.argv, "options": options,
                       "runs": [{"run_id": s.run_id, "scenario_file": s.scenario_file,
                                 "params": s.params, "mc_index": s.mc_index, "seed": s.seed,
                                 "input_hash": s.input_hash} for s in specs]},
                      indent=1) + "\n"


def _probe(address: str) -> None:
    """Fail at once (not after the client's timeout) when nothing listens at a tcp address."""
    m = re.fullmatch(r"(?:tcp://)?\[?([^\]/]+?)\]?:(\d+)/?", address.strip())
    if not m:
        if address.startswith(("tls://", "ucx://", "inproc://", "ws://", "wss://")):
            return
        raise BatchError(f"--scheduler '{address}': expected tcp://host:port",
                         fix="e.g. --scheduler tcp://127.0.0.1:8786")
    try:
        socket.create_connection((m.group(1), int(m.group(2))), timeout=5).close()
    except OSError as exc:
        raise BatchError(f"cannot reach the Dask scheduler at {address}: {exc.strerror or exc}",
                         fix="start one with 'dask scheduler' and check the address "
                             "(tcp://host:8786)") from None


def _client(workers: int, scheduler: str | None, tmp: Path | None = None):
    """(client, cluster or None). Raises BatchError when the scheduler is unreachable.
    ``tmp``: the local workers' directory (their scratch space and temporary files)."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        _probe(scheduler)
        try:
            return Client(scheduler, timeout="15s", set_as_default=False), None
        except (OSError, TimeoutError) as exc:
            raise BatchError(f"cannot reach the Dask scheduler at {scheduler}: {exc}",
                             fix="start one with 'dask scheduler' and check the address "
                                 "(tcp://host:8786)") from None
    import dask

    # non-daemonic worker processes: a run may start processes of its own (parallel EPANET
    # experiments in identification), which daemonic processes may not
    local = {} if tmp is None else {"temporary-directory": str(tmp)}
    with dask.config.set({"distributed.worker.daemon": False, **local}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None,
                               # no dashboard, and the scheduler's remaining HTTP routes
                               # on a free port (never 8787, which may be taken)
                               scheduler_kwargs={"dashboard": False,
                                                 "dashboard_address": "127.0.0.1:0"},
                               # CRITICAL: a worker whose heartbeat meets the scheduler
                               # closing at the batch's end logs a traceback at ERROR (a
                               # shutdown race in distributed); a run's own failure reaches
                               # the client through its future and becomes a failed row
                               silence_logs=logging.CRITICAL,
                               **({} if tmp is None else {"local_directory": str(tmp)}))
    return Client(cluster, set_as_default=False), cluster


def _checked_targets(specs: Sequence[RunSpec], out: str | Path) -> Path:
    """The absolute batch directory, after checking (before any work) that it is new, empty or a
    dwqc batch, and that every run directory lies inside ``OUT/runs`` and may be replaced."""
    out = check_output_target(out, owned=is_dwqc_batch, marker=BATCH_MARKER, what="batch")
    runs = out / "runs"
    for s in specs:
        target = Path(os.path.abspath(run_dir(out, s)))
        if target.parent != runs:
            raise BatchError(f"run '{s.run_id}' would be written outside {runs}",
                             file=s.scenario_file, field="name",
                             fix="give the scenario a plain name")
        check_output_target(target)
    return out


def run_batch(specs: Sequence[RunSpec], out: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, report: bool | None = None,
              progress: Progress | None = None, options: dict[str, Any] | None = None
              ) -> BatchResult:
    """Execute the runs of ``specs`` that are not complete in ``out``; write summary.parquet.

    ``workers``: LocalCluster processes (default: CPU count, at most the runs to do).
    ``report``: write each run's report.html (default: each scenario's ``outputs.report``).
    A KeyboardInterrupt cancels what is left, writes the summary (pending rows) and re-raises.
    The local workers' temporary files live in a private directory removed on every exit path
    (:func:`dwqc_cli.io.lifeline.private_tmpdir`)."""
    t0 = time.perf_counter()
    out = _checked_targets(specs, out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / BATCH_MARKER, "dwqc batch directory\n")
    atomic_write_text(out / "batch.json", _plan_json(specs, options or {}))
    todo = [s for s in specs if not is_complete(out, s)]
    skipped = len(specs) - len(todo)
    if progress:
        progress(skipped, len(specs), None)
    if todo:
        n = workers or os.cpu_count() or 1
        with private_tmpdir() as tmp, tmpdir_env(tmp):     # workers' temp files: removed
            return _run_todo(specs, todo, out, _client(max(1, min(n, len(todo))), scheduler,
                                                       tmp), t0, skipped, report, progress)
    path, df = write_summary(specs, out)
    return BatchResult(out=out, summary_path=path, summary=df, total=len(specs), ran=0,
                       skipped=skipped, failed=0, wall_s=time.perf_counter() - t0)


def _end_local_workers(cluster) -> None:
    """After Ctrl-C or SIGTERM: end the local cluster's worker processes at once (their runs
    are cancelled; a graceful close waits seconds for a run busy in EPANET). What they were
    writing is in staging directories named after them, swept by the next run."""
    for worker in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(worker, "pid", None)
        if isinstance(pid, int) and pid > 0:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


def _run_todo(specs, todo, out: Path, client_cluster, t0: float, skipped: int, report,
              progress) -> BatchResult:
    """The runs of ``todo`` on the client; summary.parquet rewritten as each row completes
    (a kill -9 leaves it at most one run behind) and once more at the end, however it ends."""
    from dask.distributed import as_completed

    client, cluster = client_cluster
    failed = 0
    interrupted = False
    futures = []
    try:
        # one partition + identification per plant, in parallel across plants, before
        # the runs: otherwise every worker's first run of a plant identifies it again
        warm = warm_up_specs(todo)
        if warm and (len(warm) < len(todo)):
            client.gather(client.map(warm_up, warm, pure=False,
                                     key=[f"dwqc-warm-{i}-{s.input_hash[:12]}"
                                          for i, s in enumerate(warm)]))
        futures = client.map(execute_run, todo, out=str(out), report=report, pure=False,
                             key=[f"dwqc-run-{s.run_id}-{s.input_hash[:12]}" for s in todo])
        spec_of = {f.key: s for f, s in zip(futures, todo)}
        done = skipped
        for fut in as_completed(futures, loop=client.loop):
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker died or could not run it
                spec = spec_of[fut.key]
                row = {**base_row(spec, out), "status": "failed",
                       "error": f"{type(exc).__name__}: {exc}"}
                atomic_write_text(out / "rows" / f"{spec.run_id}.json",
                                  strict_json(row, indent=1) + "\n")
            failed += row.get("status") != "ok"
            done += 1
            write_summary(specs, out)
            if progress:
                progress(done, len(specs), row)
    except KeyboardInterrupt:
        interrupted = True
        for f in futures:
            f.cancel()
        raise
    finally:
        client.close()
        if cluster is not None:
            if interrupted:
                _end_local_workers(cluster)
            cluster.close()
        path, df = write_summary(specs, out)
    return BatchResult(out=out, summary_path=path, summary=df, total=len(specs), ran=len(todo),
                       skipped=skipped, failed=failed, wall_s=time.perf_counter() - t0,
                       interrupted=interrupted)
