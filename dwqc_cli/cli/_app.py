"""The typer application, the global ``--debug`` flag and the error boundary."""

from __future__ import annotations

import functools
import signal
import sys
import warnings
from typing import Any, Callable

import typer
from rich.console import Console
from rich.markup import escape

from dwqc_cli._version import __version__
from dwqc_cli.cli import options  # noqa: F401  (the help layout: flags without a type)
from dwqc_cli.errors import DwqcError, printable
from dwqc_cli.io.oserrors import as_dwqc_error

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


def esc(value: Any) -> str:
    """``value`` as text that rich prints literally (a path with ``[/]`` or ``[bold]`` in it);
    every message that shows a user's path or value goes through this. Control characters
    are escaped (:func:`dwqc_cli.errors.printable`)."""
    return escape(printable(value))


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """dwqc's own notices (e.g. a discarded cache entry) as one line on stderr."""
    from dwqc_cli.io.cache import CacheNotice
    if issubclass(category, CacheNotice):
        err_console.print(f"[yellow]notice:[/] {esc(message)}", highlight=False, soft_wrap=True)
    else:
        _python_showwarning(message, category, filename, lineno, file, line)


_python_showwarning = warnings.showwarning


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
    warnings.showwarning = _show_warning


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
                err_console.print(f"[bold red]error:[/] {esc(p)}", highlight=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            err_console.print("[yellow]interrupted[/]")
            raise typer.Exit(130) from None
        except Exception as exc:  # noqa: BLE001
            if _state["debug"]:
                raise
            known = as_dwqc_error(exc)
            if known is not None:       # disk full, read-only, out of memory, ...: one line
                err_console.print(f"[bold red]error:[/] {esc(known.one_line())}",
                                  highlight=False, soft_wrap=True)
                raise typer.Exit(known.exit_code) from None
            err_console.print(f"[bold red]internal error:[/] {type(exc).__name__}: {esc(exc)} "
                              "(run with --debug for the traceback and report it)",
                              highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None

    return wrapper


def hydraulics_warning(check: dict | None) -> None:
    """kpis.json ``hydraulics`` (EPANET's hydraulics not physical: negative pressures) as a
    warning on stderr, printed before any result; nothing when they are physical."""
    if check and not check.get("physical", True):
        err_console.print(f"[bold yellow]warning: hydraulics not physical:[/] "
                          f"{esc(check['message'])}", highlight=False, soft_wrap=True)


def not_built(stage: str) -> None:
    err_console.print(f"[yellow]dwqc {stage}[/] is not built yet in this version.")
    raise typer.Exit(2)


def _terminate(signum: int, frame: Any) -> None:
    # SIGTERM unwinds like Ctrl-C: every ``finally`` runs (EPANET temp files, staging dirs)
    raise KeyboardInterrupt


def main() -> None:
    """Console-script entry point."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate)
    try:
        app()
    except SystemExit as exc:
        sys.exit(exc.code)
