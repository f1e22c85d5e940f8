"""`dwqc report RUN_DIR [RUN_DIR ...] [--out report.html]` — one self-contained HTML page."""

from __future__ import annotations

from pathlib import Path

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, esc, guarded


@app.command("report", short_help="Self-contained HTML report of one run or a comparison of several.")
@guarded
def report(
    run_dirs: list[Path] = typer.Argument(..., metavar="RUN_DIR...", help="Run directories written by 'dwqc simulate' "
                                                     "or 'dwqc batch' (several: a comparison)."),
    out: Path | None = typer.Option(None, "--out", "-o",
                                    help="HTML file to write (default: RUN_DIR/report.html for "
                                         "one run, ./report.html for several)."),
) -> None:
    """Write one self-contained HTML report (plots embedded; opens offline) of one or more runs:
    network map, chlorine against the band and the tightened band, booster values, operational
    states and omega, KPI and solver tables, and a side-by-side comparison of several runs."""
    path = api.report(run_dirs, out)
    console.print(f"report in {esc(path)}", highlight=False)
