"""The typer application, the global ``--debug`` flag and the error boundary."""

from __future__ import annotations

import functools
import sys
from typing import Any, Callable

import typer
from rich.console import Console

from dwqc_cli import __version__
from dwqc_cli.errors import DwqcError

app = typer.Typer(
    name="dwqc",
    help="Chlorine residual control for drinking-water networks: partition, identify, "
         "robustly feasible MPC in closed loop against EPANET, through faults.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()
err_console = Console(stderr=True)
_state = {"debug": False}


def _version(value: bool) -> None:
    if value:
        from dwqc_cli.plant import epanet_version
        console.print(f"dwqc {__version__} (EPANET {epanet_version()})")
        raise typer.Exit()


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    _state["debug"] = debug


def debug_enabled() -> bool:
    return _state["debug"]


def guarded(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn dwqc errors into one line on stderr and their exit code (traceback with --debug)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, SystemExit):
            raise
        except DwqcError as exc:
            if _state["debug"]:
                raise
            problems = getattr(exc, "problems", None) or [exc.one_line()]
            for p in problems:
                err_console.print(f"[bold red]error:[/] {p}", highlight=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            err_console.print("[yellow]interrupted[/]")
            raise typer.Exit(130) from None
        except Exception as exc:  # noqa: BLE001
            if _state["debug"]:
                raise
            err_console.print(f"[bold red]internal error:[/] {type(exc).__name__}: {exc} "
                              "(run with --debug for the traceback and report it)",
                              highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None

    return wrapper


def not_built(stage: str) -> None:
    err_console.print(f"[yellow]dwqc {stage}[/] is not built yet in this version.")
    raise typer.Exit(2)


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except SystemExit as exc:
        sys.exit(exc.code)
