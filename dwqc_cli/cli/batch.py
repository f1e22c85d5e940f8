"""`dwqc batch FILES... [--grid key=v1,v2 ...] [--monte-carlo N --seed S] [--out DIR]
[--workers N] [--scheduler ADDRESS]` — many runs on Dask, resumable."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import typer
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)
from rich.table import Table

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, err_console, esc, guarded
from dwqc_cli.cli.options import out_option, quiet_option, report_option, workers_option
from dwqc_cli.results.story import percent


def _sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def summary_table(df, limit: int = 30) -> Table:
    t = Table(title=f"batch: {len(df)} runs")
    # headers on two lines so that an 80-column terminal shows them whole
    for c in ("run", "status", "in band", "constant\nin band", "tightened\nband",
              "min\nmg/L", "injected\nkg", "wall\ns"):
        # a run id is never cut: the grid point it names is what tells the rows apart
        t.add_column(c, justify="left" if c in ("run", "status") else "right",
                     overflow="fold" if c == "run" else "ellipsis")

    def f(v: Any, spec: str = ".3f") -> str:
        try:
            return "-" if v is None or v != v else format(v, spec)
        except (TypeError, ValueError):
            return str(v)

    def pct(v: Any) -> str:
        try:
            return "-" if v is None or v != v else percent(float(v))
        except (TypeError, ValueError):
            return str(v)

    for _, r in df.head(limit).iterrows():
        style = {"ok": "green", "failed": "red"}.get(r["status"], "yellow")
        t.add_row(str(r["run_id"]), f"[{style}]{r['status']}[/]",
                  pct(r.get("in_band_fraction_overall")),
                  pct(r.get("constant_in_band_fraction_overall")),
                  pct(r.get("tightened_band_fraction_overall")),
                  f(r.get("chlorine_min_mg_L")), f(r.get("chlorine_injected_kg"), ".2f"),
                  f(r.get("wall_s"), ".1f"))
    if len(df) > limit:
        t.caption = f"... {len(df) - limit} more rows in summary.parquet"
    return t


@app.command("batch", short_help="Many runs (scenarios x grid x Monte-Carlo) on Dask; resumable; summary.parquet.")
@guarded
def batch(
    files: list[Path] = typer.Argument(..., metavar="FILE", help="Scenario YAML files."),
    grid: list[str] = typer.Option([], "--grid", "-g", metavar="KEY=V1,V2",
                                   help="Dotted scenario path and values, e.g. "
                                        "controller.safety_zone=0.02,0.03 or time.duration=6h; "
                                        "repeat for a Cartesian product."),
    monte_carlo: int | None = typer.Option(None, "--monte-carlo", "-n", metavar="N",
                                           help="Monte-Carlo samples of the 'uncertainty' section "
                                                "per scenario and grid point (scenarios without "
                                                "one get demand 0.1, bulk 0.2, wall 0.2)."),
    seed: int = typer.Option(0, "--seed", help="Batch seed; sample i uses the same uncertainty "
                                               "seed in every scenario."),
    out: Path = out_option("Batch directory: summary.parquet, runs/<run_id>/, rows/.",
                           Path("runs/batch")),
    workers: int | None = workers_option("LocalCluster worker processes (default: CPU count)."),
    scheduler: str | None = typer.Option(None, "--scheduler", metavar="ADDRESS",
                                         help="Existing Dask scheduler, e.g. tcp://host:8786 "
                                              "(workers need the same files at the same paths "
                                              "and DASK_DISTRIBUTED__WORKER__DAEMON=False)."),
    report: bool | None = report_option(),
    quiet: bool = quiet_option(),
    require: list[str] = typer.Option(
        [], "--require", "-r", metavar="KPI>=X",
        help="CI gate: every run must meet it, e.g. \"in_band_fraction_overall>=0.99\" "
             "(shares 0..1, or 99%; ops >= <= > < == !=; any summary.parquet KPI column); "
             "repeat for several. Exit 1 when a run misses one, after the whole batch ran."),
    junit: Path | None = typer.Option(None, "--junit", metavar="FILE",
                                      help="Write JUnit XML: one testcase per run, failures "
                                           "carry the KPI, its value and the threshold."),
) -> None:
    """Run scenarios x grid x Monte-Carlo samples on Dask and write summary.parquet (one row
    per run). Failed runs are recorded, not fatal; re-running the same command skips runs that
    are complete with the same inputs (content hash), so an interrupted batch resumes. Exits 1
    when any run failed or missed a --require (after the whole batch ran)."""
    from dwqc_cli.batch.gate import parse_requirements
    requirements = parse_requirements(require)   # bad syntax: one line, exit 2, nothing run
    if scheduler and workers:
        err_console.print("[yellow]warning:[/] --workers is ignored with --scheduler "
                          "(the cluster's workers run the batch)")
    previous = signal.signal(signal.SIGTERM, _sigterm)
    columns = (SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(),
               MofNCompleteColumn(),
               TextColumn("[green]{task.fields[ok]} ok[/] [red]{task.fields[failed]} failed[/]"
                          " [dim]{task.fields[skipped]} skipped[/]"),
               TimeElapsedColumn(), TimeRemainingColumn())
    try:
        with Progress(*columns, console=err_console, disable=quiet) as bar:
            task = bar.add_task("batch: planning the runs", total=None, ok=0, failed=0,
                                skipped=0)
            counts = {"ok": 0, "failed": 0}

            def progress(done: int, total: int, row: dict | None) -> None:
                if row is None:    # the plan is known; the workers start next
                    bar.update(task, completed=done, total=total, skipped=done,
                               description="batch: running on Dask (workers starting)"
                               if done < total else "batch: every run complete before")
                    return
                counts["ok" if row.get("status") == "ok" else "failed"] += 1
                bar.update(task, completed=done, total=total, **counts,
                           description=f"batch ({row['run_id']})")
                if row.get("status") != "ok":
                    bar.console.print(f"[red]failed:[/] {esc(row['run_id'])}: {esc(row.get('error'))}",
                                      highlight=False, soft_wrap=True)

            result = api.batch([str(f) for f in files], out, grid=grid, monte_carlo=monte_carlo,
                               seed=seed, workers=workers, scheduler=scheduler, report=report,
                               progress=progress)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if not quiet:
        console.print(summary_table(result.summary))
    console.print(f"{result.total} runs: {result.ran} ran ({result.failed} failed), "
                  f"{result.skipped} complete before; {result.wall_s:.1f} s; summary in "
                  f"{esc(result.summary_path)}", highlight=False)
    missed = _gate(result, requirements, junit) if (requirements or junit) else 0
    if result.failed or missed:
        raise typer.Exit(1)


def _gate(result, requirements, junit: Path | None) -> int:
    """Check every run against the requirements, print the misses, write the JUnit file;
    returns the number of runs that missed a requirement."""
    from dwqc_cli.batch.gate import check, junit_xml, miss_text
    from dwqc_cli.io.atomic import atomic_write_text

    verdicts = check(result.summary.to_dict("records"), requirements)
    missed = [v for v in verdicts if v.status == "ok" and v.misses]
    for v in missed:
        err_console.print(f"[red]requirement missed:[/] {esc(v.run_id)}: "
                          + "; ".join(esc(miss_text(q, val)) for q, val in v.misses),
                          highlight=False, soft_wrap=True)
    if requirements:
        ok = sum(v.passed for v in verdicts)
        console.print(f"gate: {ok} of {len(verdicts)} runs meet "
                      + ", ".join(esc(str(q)) for q in requirements), highlight=False)
    if junit is not None:
        path = atomic_write_text(junit, junit_xml(verdicts, requirements))
        console.print(f"JUnit report in {esc(path)}", highlight=False)
    return len(missed)
