"""Where dwqc may write a run: the rule that keeps a user's files safe.

dwqc replaces a directory only when it is a dwqc run directory (it holds the :data:`RUN_MARKER`
file dwqc writes into every run, or a ``manifest.json`` written by an older dwqc) or an empty
directory. Anything else -- a file, a symbolic link, a directory with other content, the current
directory or one of its parents, the file-system root -- is refused with a
:class:`~dwqc_cli.errors.ScenarioError` (exit 2) that names the path and the fix, before any
work. So is a target whose parent cannot be written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

from dwqc_cli.errors import ScenarioError
from dwqc_cli.io.safefile import read_capped

RUN_MARKER = ".dwqc-run"
"""Name of the marker file in every run directory dwqc writes."""
BATCH_MARKER = ".dwqc-batch"
"""Name of the marker file in every batch directory dwqc writes."""

_FIX_NEW = "give a new directory (e.g. runs/NAME), an empty one, or one of dwqc's own run directories"


def _has_json_keys(path: Path, keys: tuple[str, ...], max_bytes: int) -> bool:
    """True when ``path`` is a JSON object (at most ``max_bytes``) holding every key."""
    try:                      # (read_capped: no link, FIFO or device is opened)
        data = json.loads(read_capped(path, max_bytes).decode("utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and all(k in data for k in keys)


def is_dwqc_run(directory: str | Path) -> bool:
    """True when ``directory`` holds dwqc's run marker, or a ``manifest.json`` that an older
    dwqc wrote (a JSON object with ``dwqc_version`` and ``stages_s``)."""
    d = Path(directory)
    return (d / RUN_MARKER).is_file() or _has_json_keys(d / "manifest.json",
                                                         ("dwqc_version", "stages_s"), 1 << 20)


def is_dwqc_batch(directory: str | Path) -> bool:
    """True when ``directory`` holds dwqc's batch marker, or a ``batch.json`` plan that an
    older dwqc wrote (a JSON object with ``runs`` and ``options``)."""
    d = Path(directory)
    return (d / BATCH_MARKER).is_file() or _has_json_keys(d / "batch.json",
                                                           ("runs", "options"), 64 << 20)


def _refuse(path: str | Path, message: str, fix: str, field: str | None) -> ScenarioError:
    return ScenarioError(message, file=str(path), field=field, fix=fix)


PACKAGE_DIR = Path(__file__).resolve().parent.parent
"""dwqc's own code (the installed ``dwqc_cli`` package): never a place for results."""


def refuse_inside_package(path: str | Path, field: str | None = None, what: str = "results"
                          ) -> None:
    """Raise :class:`ScenarioError` where ``path`` lies inside dwqc's package directory
    (:data:`PACKAGE_DIR`): writing there would mix results with dwqc's code (and an upgrade
    or reinstall would delete them)."""
    try:
        target = Path(os.path.abspath(os.path.expanduser(str(path)))).resolve()
    except (OSError, RuntimeError):
        return
    if target == PACKAGE_DIR or PACKAGE_DIR in target.parents:
        raise _refuse(str(path), f"is inside dwqc's own package ({PACKAGE_DIR}); {what} never "
                      "go among its code", "give a path outside it (e.g. runs/NAME in your "
                      "project directory)", field)


def _read_only(directory: Path) -> bool:
    """True when ``directory`` lies on a file system mounted read-only."""
    try:
        return bool(os.statvfs(directory).f_flag & getattr(os, "ST_RDONLY", 1))
    except OSError:
        return False


def check_output_target(path: str | Path, *, field: str | None = None,
                        owned: Callable[[Path], bool] = is_dwqc_run,
                        marker: str = RUN_MARKER, what: str = "run") -> Path:
    """The absolute run directory for ``path`` if dwqc may (re)place it, else raise
    :class:`ScenarioError` naming ``path`` (and ``field``, e.g. ``outputs.dir``) and the fix.

    Allowed: a path that does not exist yet (its nearest existing parent a writable directory),
    an empty directory, or a dwqc run directory. Refused: an existing file, a symbolic link,
    any other directory, a path whose directory is a symbolic link (``runs/`` linked elsewhere),
    the current directory or one of its parents, the root. ``owned`` and
    ``marker`` say what counts as dwqc's own directory (default: a run directory), ``what``
    names it in the message."""
    text = str(path)
    if not text.strip() or "\x00" in text:
        raise _refuse(repr(text), "not a usable directory name", "give a directory path", field)
    p = Path(os.path.abspath(os.path.expanduser(text)))
    if p.is_symlink():
        raise _refuse(text, "is a symbolic link; dwqc never replaces a link or what it points to",
                      _FIX_NEW, field)
    if p.parent.is_symlink():      # e.g. runs/ -> elsewhere: writes would land through the link
        raise _refuse(text, f"its directory '{p.parent}' is a symbolic link; dwqc never writes "
                      "through a link", "give the real directory (or remove the link)", field)
    try:
        target = p.resolve()
        cwd = Path.cwd().resolve()
    except (OSError, RuntimeError) as exc:
        raise _refuse(text, f"cannot resolve the path ({exc})", "give a plain directory path",
                      field) from None
    if target == Path(target.anchor):
        raise _refuse(text, "is the file-system root", _FIX_NEW, field)
    refuse_inside_package(target, field)
    if target == cwd or target in cwd.parents:
        raise _refuse(text, "is the current directory or contains it; dwqc would replace it",
                      _FIX_NEW, field)
    if target.exists():
        if not target.is_dir():
            raise _refuse(text, "exists and is not a directory; dwqc never replaces a file",
                          "give a directory path that is not an existing file", field)
        try:
            empty = not any(target.iterdir())
        except OSError as exc:
            raise _refuse(text, f"cannot list the directory ({exc.strerror or exc})", _FIX_NEW,
                          field) from None
        if not empty and not owned(target):
            raise _refuse(text, f"exists and is not a dwqc {what} directory (no {marker} "
                          "marker); dwqc replaces or writes into only its own directories or "
                          "empty ones", _FIX_NEW, field)
    parent = target.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise _refuse(text, f"'{parent}' is a file, not a directory", _FIX_NEW, field)
    if not os.access(parent, os.W_OK | os.X_OK):
        if _read_only(parent):
            raise _refuse(text, f"'{parent}' is on a read-only file system",
                          "give --out on a writable file system", field)
        raise _refuse(text, f"cannot write in '{parent}' (permission denied)",
                      "give a directory you can write to", field)
    return target


REPORT_MARK = b'name="dwqc-plots"'
"""What every report.html dwqc writes carries in its head (a ``<meta name="dwqc-plots">``)."""


def is_dwqc_report(path: str | Path) -> bool:
    """True when ``path`` is a regular file whose first 4 KiB carry dwqc's report mark."""
    p = Path(path)
    try:
        if p.is_symlink() or not p.is_file():
            return False
        with open(p, "rb") as fh:
            return REPORT_MARK in fh.read(4096)
    except OSError:
        return False


def check_report_target(path: str | Path) -> Path:
    """The absolute report file for ``path`` if dwqc may write it (new, or a report dwqc wrote),
    else raise :class:`ScenarioError` naming it and the fix: a directory, a link or any other
    existing file is never replaced; the parent must be writable."""
    text = str(path)
    fix = "give a new file name (e.g. report.html) or one of dwqc's own reports"
    if not text.strip() or "\x00" in text:
        raise _refuse(repr(text), "not a usable file name", fix, "--out")
    p = Path(os.path.abspath(os.path.expanduser(text)))
    if p.is_symlink():
        raise _refuse(text, "is a symbolic link; dwqc never replaces a link", fix, "--out")
    if p.is_dir():
        raise _refuse(text, "is a directory, not a report file", fix, "--out")
    refuse_inside_package(p, "--out", "reports")
    if p.exists() and not is_dwqc_report(p):
        raise _refuse(text, "exists and is not a report dwqc wrote; dwqc never replaces "
                      "another file", fix, "--out")
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise _refuse(text, f"cannot write in '{parent}'", "give a directory you can write to",
                      "--out")
    return p
