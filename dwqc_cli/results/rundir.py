"""Run directories that are never half-written and never replace what is not dwqc's.

A run is written into a hidden staging directory beside its target (``runs/.<name>.partial-<pid>``)
and swapped into place when complete, so a killed run leaves the previous results untouched and
no partial file under ``runs/<name>/``. Every run directory holds the marker file
:data:`~dwqc_cli.io.RUN_MARKER`; the target is replaced only when it is such a run directory (or
an older dwqc run with its ``manifest.json``) or empty (:func:`~dwqc_cli.io.check_output_target`,
checked when the directory is set up and again just before the swap). The swap is journalled
and locked (:mod:`dwqc_cli.io.swap`): a kill between its two renames is undone by the next
writer of the target, and two commits into one target take turns.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from dwqc_cli._version import __version__
from dwqc_cli.io import RUN_MARKER, check_output_target, pid_alive
from dwqc_cli.io.atomic import sweep_dead
from dwqc_cli.io.swap import recover, swap_in, target_lock
from dwqc_cli.io.atomic import atomic_write_bytes, atomic_write_text

__all__ = ["RunDirectory", "atomic_write_bytes", "atomic_write_text", "check_output_target"]

_pid_alive = pid_alive     # old name


def recover_target(target: str | Path) -> list[str]:
    """Before writing ``target``: undo a commit into it that a killed process left between its
    renames (the previous run is put back), then remove dead processes' staging and old
    copies. Returns what was restored (one line each). Nothing when the parent is missing."""
    target = Path(target)
    if not target.parent.is_dir():
        return []
    with target_lock(target):
        done = recover(target)
        for tag in ("partial", "old"):
            sweep_dead(target.parent, f".{target.name}.{tag}-")
    return done


class RunDirectory:
    """Stage files for ``target``; :meth:`commit` swaps them in, :meth:`abort` drops them.

    Raises :class:`~dwqc_cli.errors.ScenarioError` (before anything is written) when ``target``
    is not a place dwqc may write a run (see :func:`~dwqc_cli.io.check_output_target`)."""

    def __init__(self, target: str | Path):
        self.target = check_output_target(target)
        self.target.parent.mkdir(parents=True, exist_ok=True)
        recover_target(self.target)
        self.staging = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.partial-{os.getpid()}-",
                                             dir=self.target.parent))
        os.chmod(self.staging, 0o755)
        atomic_write_text(self.staging / RUN_MARKER, f"dwqc {__version__} run directory\n")

    def _sweep(self) -> None:
        """Remove staging directories left by killed runs (their process is gone)."""
        recover_target(self.target)

    def path(self, name: str) -> Path:
        return self.staging / name

    def write_text(self, name: str, text: str) -> Path:
        return atomic_write_text(self.staging / name, text)

    def write_bytes(self, name: str, data: bytes) -> Path:
        return atomic_write_bytes(self.staging / name, data)

    def commit(self) -> Path:
        """Swap the staged run into place. The target is checked again first: a directory that
        appeared meanwhile and is not a dwqc run is never replaced (the staging is dropped)."""
        try:
            with target_lock(self.target):
                recover(self.target)
                check_output_target(self.target)
                return swap_in(self.staging, self.target)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def __enter__(self) -> "RunDirectory":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
