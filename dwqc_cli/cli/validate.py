"""`dwqc validate FILE...` — check scenarios against the schema and their networks."""

from __future__ import annotations

from pathlib import Path

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, err_console, esc, guarded, hydraulics_warning
from dwqc_cli.errors import DwqcError


@app.command("validate")
@guarded
def validate(files: list[Path] = typer.Argument(..., metavar="FILE",
                                               help="Scenario YAML files.")) -> None:
    """Check scenario files: schema, ids in the network, times inside the duration, bounds."""
    failed = 0
    for f in files:
        problems = api.validate(f)
        if problems:
            failed += 1
            for p in problems:
                err_console.print(f"[bold red]error:[/] {esc(p)}", highlight=False, soft_wrap=True)
        else:
            try:
                check = api.hydraulics_check(f)
            except DwqcError as exc:
                failed += 1
                err_console.print(f"[bold red]error:[/] {esc(exc.one_line())}", highlight=False,
                                  soft_wrap=True)
                continue
            for note in api.load(f).notes:
                err_console.print(f"[yellow]warning:[/] {esc(note)}", highlight=False,
                                  soft_wrap=True)
            hydraulics_warning(check)
            console.print(f"[green]ok[/] {esc(f)}" + ("" if check["physical"] else
                          " (schema and network; hydraulics not physical, see the warning)"),
                          highlight=False)
    if failed:
        raise typer.Exit(2)
