"""`dwqc schema` — write the scenario JSON Schema generated from the pydantic models."""

from __future__ import annotations

from pathlib import Path

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, esc, guarded
from dwqc_cli.cli.options import out_option


@app.command("schema")
@guarded
def schema(out: Path = out_option("Where to write it.", api.SCHEMA_PATH),
           stdout: bool = typer.Option(False, "--stdout", help="Print instead of writing.")) -> None:
    """Write schemas/scenario.schema.json (editors validate scenarios against it)."""
    if stdout:
        typer.echo(api.schema_text(), nl=False)
        return
    path = api.write_schema(out)
    console.print(f"wrote {esc(path)}", highlight=False)
