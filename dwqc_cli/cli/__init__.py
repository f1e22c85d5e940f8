"""The ``dwqc`` command line (typer). Commands parse arguments, call :mod:`dwqc_cli.api` and print.

Each command lives in its own module here and registers itself on :data:`app`. Errors a user can
cause print one line and exit 2 (3 for plant/solver failures); ``--debug`` shows the traceback.
"""

from __future__ import annotations

import importlib

from dwqc_cli.cli._app import app, main  # noqa: F401

COMMANDS = ("validate", "schema", "partition", "identify", "simulate", "batch", "report", "scenario",
            "operation")

for _name in COMMANDS:
    importlib.import_module(f"dwqc_cli.cli.{_name}")
