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


PARTITION_MARKER = ".dwqc-partition"
"""Name of the marker file in every directory ``dwqc partition --out`` writes."""


def is_dwqc_partition(directory: str | Path) -> bool:
    """True when ``directory`` holds the partition marker, a ``partition.json`` that an older
    ``dwqc partition --out`` wrote (a JSON object with ``scenario``, ``network`` and
    ``states``), or is a dwqc run directory (its partition.json gives the report its zones)."""
    d = Path(directory)
    return ((d / PARTITION_MARKER).is_file() or is_dwqc_run(d)
            or _has_json_keys(d / "partition.json", ("scenario", "network", "states"), 64 << 20))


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
    return REPORT_MARK in _head(Path(path))


def _head(path: Path, n: int = 4096) -> bytes:
    """The first ``n`` bytes of a regular file (b"" for a link, a directory or an error)."""
    try:
        if path.is_symlink() or not path.is_file():
            return b""
        with open(path, "rb") as fh:
            return fh.read(n)
    except OSError:
        return b""


EXPORT_MARK = b"dwqc export of run"
"""What every .inp ``dwqc export`` writes carries in its first comment block."""
SETPOINTS_CSV_HEADER = b"time,element,quantity,value,unit,source"
"""The first line of every set-points CSV ``dwqc advise --out`` writes."""


def is_dwqc_export(path: str | Path) -> bool:
    """True when ``path`` is a regular file whose first 4 KiB carry dwqc export's comment."""
    return EXPORT_MARK in _head(Path(path))


def is_dwqc_setpoints(path: str | Path) -> bool:
    """True when ``path`` is a set-points file ``dwqc advise --out`` wrote: a CSV starting
    with :data:`SETPOINTS_CSV_HEADER`, or a JSON object with ``setpoints`` and ``audit``."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        return _head(p, len(SETPOINTS_CSV_HEADER)) == SETPOINTS_CSV_HEADER
    return p.is_file() and not p.is_symlink() and _has_json_keys(p, ("setpoints", "audit"),
                                                                   16 << 20)


def check_file_target(path: str | Path, *, owned: Callable[[Path], bool], what: str,
                      fix: str, field: str = "--out") -> Path:
    """The absolute file for ``path`` if dwqc may write it there (new, or a file of its own
    that ``owned`` recognises), else raise :class:`ScenarioError` naming it and the fix, before
    any work: a directory, a link or any other existing file is never replaced; the target is
    never inside dwqc's package; its nearest existing parent must be a writable directory.

    Parameters
    ----------
    path : path
        The file to write.
    owned : callable
        True for an existing file dwqc wrote itself (and may replace).
    what : str
        What dwqc writes there, for the messages (e.g. "report", "exported .inp").
    fix : str
        The fix the message gives.
    field : str
        The option or field named in the message.

    Returns
    -------
    Path
        The absolute path.
    """
    text = str(path)
    if not text.strip() or "\x00" in text:
        raise _refuse(repr(text), "not a usable file name", fix, field)
    p = Path(os.path.abspath(os.path.expanduser(text)))
    if p.is_symlink():
        raise _refuse(text, "is a symbolic link; dwqc never replaces a link", fix, field)
    if p.is_dir():
        raise _refuse(text, f"is a directory, not a {what} file", fix, field)
    refuse_inside_package(p, field, f"{what}s")
    if p.exists() and not owned(p):
        article = "an" if what[:1].lower() in "aeiou" else "a"
        raise _refuse(text, f"exists and is not {article} {what} dwqc wrote; dwqc never "
                      "replaces another file", fix, field)
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise _refuse(text, f"cannot write in '{parent}'", "give a directory you can write to",
                      field)
    return p


def check_report_target(path: str | Path) -> Path:
    """The absolute report file for ``path`` if dwqc may write it (new, or a report dwqc wrote),
    else raise :class:`ScenarioError` naming it and the fix (:func:`check_file_target`)."""
    return check_file_target(path, owned=is_dwqc_report, what="report",
                             fix="give a new file name (e.g. report.html) or one of dwqc's own "
                             "reports")
