"""`dwqc advise` (one control step on live measurements) and `dwqc export` (a run's schedule
out to a plain EPANET .inp)."""

from __future__ import annotations

from pathlib import Path

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, err_console, esc, guarded
from dwqc_cli.cli.options import scenario_file, scenario_option


@app.command("advise", short_help="One control step on live measurements: booster set-points.")
@guarded
def advise(
    scenario: Path = scenario_option(),
    state: Path = typer.Option(..., "--state", help="State directory (new, or one an earlier "
                               "'dwqc advise' of this scenario wrote)."),
    measurements: Path | None = typer.Option(None, "--measurements", "-m", help="Newest "
                                             "readings: .csv, .parquet or .jsonl (time, "
                                             "element, quantity, value, unit)."),
    at: str | None = typer.Option(None, "--at", help="The step's clock time (ISO 8601) or "
                                  "seconds since the state's start (default: the newest "
                                  "reading's time)."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Write the set-points here "
                                    "(.csv, else JSON with the audit record)."),
    start: str | None = typer.Option(None, "--start", help="A new state's step 0: the clock "
                                     "time of the scenario's time 0 (the .inp's patterns and "
                                     "the models start there); default the first call's time."),
) -> None:
    """Read the newest measurements, step the scenario's controller on them (its state kept
    in --state: versioned, written atomically, locked), print one audit line (inputs seen,
    state, decision, fallbacks, anomalies) and the booster set-points for the next control
    step. A repeated call for the same time gives the same answer; bad readings are named
    and never stop it."""
    sp = api.advise(scenario_file(scenario), state, measurements, at=at, out=out, start=start)
    err_console.print(esc(sp.audit_line()), highlight=False, soft_wrap=True)
    if out is None:
        console.print(esc(sp.frame().to_csv(index=False).rstrip()), highlight=False,
                      soft_wrap=True)
    else:
        console.print(f"set-points in {esc(out)}", highlight=False)


@app.command("export", short_help="A run's booster schedule as a plain EPANET .inp.")
@guarded
def export(
    run_dir: Path = typer.Argument(..., metavar="RUN_DIR", help="Run directory written by "
                                   "'dwqc simulate'."),
    inp: Path = typer.Option(..., "--inp", help="The .inp to write."),
) -> None:
    """Write the run's network with every booster's applied schedule as an EPANET time
    pattern (pattern step = control step), the run's duration and quality options and a
    comment block naming the run: it opens and replays in plain EPANET."""
    path, notes = api.export(run_dir, inp)
    for n in notes:
        err_console.print(f"[yellow]note:[/] {esc(n)}", highlight=False, soft_wrap=True)
    console.print(f"network with the run's schedule in {esc(path)}", highlight=False)
