"""`dwqc partition` — not built yet (see the project's issues)."""

from __future__ import annotations

import typer

from dwqc_cli.cli._app import app, not_built


@app.command("partition", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def partition(ctx: typer.Context) -> None:
    """(not built yet)"""
    not_built("partition")
