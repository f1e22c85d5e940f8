"""`dwqc validate FILE...` — check scenarios against the schema and their networks."""

from __future__ import annotations

from pathlib import Path

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, err_console, esc, guarded


@app.command("validate")
@guarded
def validate(files: list[Path] = typer.Argument(..., help="Scenario YAML files.")) -> None:
    """Check scenario files: schema, ids in the network, times inside the duration, bounds."""
    failed = 0
    for f in files:
        problems = api.validate(f)
        if problems:
            failed += 1
            for p in problems:
                err_console.print(f"[bold red]error:[/] {esc(p)}", highlight=False, soft_wrap=True)
        else:
            console.print(f"[green]ok[/] {esc(f)}", highlight=False)
    if failed:
        raise typer.Exit(2)
