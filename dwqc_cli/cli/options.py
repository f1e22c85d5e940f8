"""The options several commands share, defined once so that their names, short flags,
defaults and help read the same in every ``--help`` (tests/test_cli_help.py checks it), and
the help layout: a flag (takes no value) shows no type, a fixed set of values is listed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from typer.core import TyperOption

DEFAULT_SCENARIO = Path("scenarios/pipe17_break.yaml")
"""What ``--scenario`` means when it is not given (the thesis benchmark's pipe-17 break)."""

SCENARIO_HELP = ("Scenario YAML; the default is the thesis benchmark's pipe-17 break (run from "
                 "the dwqc repository's root).")


def scenario_option() -> Any:
    """``--scenario / -s FILE``, default :data:`DEFAULT_SCENARIO` (checked by
    :func:`scenario_file`)."""
    return typer.Option(DEFAULT_SCENARIO, "--scenario", "-s", help=SCENARIO_HELP)


def scenario_file(path: Path) -> Path:
    """``path``, or a one-line error (exit 2) when it is the default and not here."""
    if path == DEFAULT_SCENARIO and not path.exists():
        from dwqc_cli.errors import ScenarioError
        raise ScenarioError("no --scenario given, and the default (the repository's "
                            f"{DEFAULT_SCENARIO}) is not here", file=str(Path.cwd()),
                            fix="pass --scenario FILE (dwqc scenario new writes one for any .inp)")
    return path


def out_option(help: str, default: Any = None) -> Any:
    """``--out / -o``: where the command writes (``help`` says what)."""
    return typer.Option(default, "--out", "-o", help=help)


def quiet_option() -> Any:
    """``--quiet / -q``: no progress bar or table."""
    return typer.Option(False, "--quiet", "-q", help="No progress bar or table.")


def report_option() -> Any:
    """``--report/--no-report``, default the scenario's ``outputs.report``."""
    return typer.Option(None, "--report/--no-report",
                        help="Write report.html in the run directory (default: the scenario's "
                             "outputs.report).")


def workers_option(help: str) -> Any:
    """``--workers / -w N`` (at least 1; default: the command's own, said in ``help``)."""
    return typer.Option(None, "--workers", "-w", min=1, help=help)


_display_type_rich = TyperOption.display_type_rich


def _flag_shows_no_type(self: TyperOption, ctx: Any) -> str | None:
    """A flag takes no value: typer would show ``<bool>`` beside it, which reads as if it did."""
    if self.is_flag:
        return None
    return _display_type_rich(self, ctx)


TyperOption.display_type_rich = _flag_shows_no_type     # every command's --help, --help too
