"""`dwqc report RUN_DIR [RUN_DIR ...] [--out report.html]` — one self-contained HTML page."""

from __future__ import annotations

from pathlib import Path

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, err_console, esc, guarded


@app.command("report", short_help="Self-contained HTML report of one run or a comparison of several.")
@guarded
def report(
    run_dirs: list[Path] = typer.Argument(..., metavar="RUN_DIR", help="Run directories written by 'dwqc simulate' "
                                                     "or 'dwqc batch' (several: a comparison)."),
    out: Path | None = typer.Option(None, "--out", "-o",
                                    help="HTML file to write (default: RUN_DIR/report.html for "
                                         "one run, ./report.html for several)."),
) -> None:
    """Write one self-contained HTML report (interactive plots embedded; opens offline) of one
    or more runs: a headline (the result and the chlorine used against constant dosing, what
    happened and when), chlorine against the band, a zoom on each fault, the network map
    coloured by in-band share, each booster against its bounds, operational states and omega,
    KPI tables, solver details folded away, and a comparison of several runs."""
    what = f"{len(run_dirs)} runs" if len(run_dirs) > 1 else esc(run_dirs[0])
    with err_console.status(f"writing the report of {what} (reading the runs, partition, "
                            "figures)", spinner="dots"):
        path = api.report(run_dirs, out)
    console.print(f"report in {esc(path)}", highlight=False)
