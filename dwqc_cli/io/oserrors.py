"""Operating-system failures with a known cause as one-line dwqc errors.

A full disk, a read-only or forbidden place, too many open files, a directory another process
filled, or memory running out are not dwqc bugs: :func:`as_dwqc_error` turns them into a
:class:`~dwqc_cli.errors.DwqcError` that names the path (or the stage that was running, see
:func:`note_stage`) and the fix. The CLI's error boundary prints it as one line and exits 2
(a place or a resource the user can fix) or 3 (memory ran out while computing).
"""

from __future__ import annotations

import errno
import threading

from dwqc_cli.errors import DwqcError, printable

_stage = threading.local()


def note_stage(name: str | None) -> None:
    """Record the stage now running (named in a MemoryError's message)."""
    _stage.name = name


def current_stage() -> str | None:
    return getattr(_stage, "name", None)


class ResourceError(DwqcError):
    """The machine ran out of something dwqc needs (disk, memory, file descriptors) or
    refused a place; exit 2 unless memory ran out while computing (3)."""


class OutOfMemory(ResourceError):
    exit_code = 3


_KNOWN = {
    errno.ENOSPC: ("no space left on the device",
                   "free disk space or give --out (or TMPDIR) on a disk with room"),
    errno.EDQUOT: ("disk quota exceeded", "free space in your quota or write elsewhere"),
    errno.EACCES: ("permission denied", "give a place you can write to (or fix its permissions)"),
    errno.EPERM: ("operation not permitted", "give a place you own"),
    errno.EROFS: ("the file system is read-only", "give --out on a writable file system"),
    errno.ENOTEMPTY: ("another process filled this directory at the same moment",
                      "run again (one run per --out at a time), or give another --out"),
    errno.EEXIST: ("another process created this path at the same moment",
                   "run again, or give another --out"),
    errno.EMFILE: ("too many open files for this process",
                   "raise the limit (ulimit -n 4096) or use fewer --workers"),
    errno.ENFILE: ("too many open files on the machine", "close other programs or run later"),
    errno.ENAMETOOLONG: ("the path is too long", "give a shorter path or run name"),
    errno.EIO: ("input/output error of the device", "check the disk, or write elsewhere"),
}


def as_dwqc_error(exc: BaseException) -> DwqcError | None:
    """The one-line error for ``exc`` when its cause is known (see the module docstring),
    else None (a real internal error)."""
    if isinstance(exc, MemoryError):
        stage = current_stage()
        where = f" during {stage}" if stage else ""
        return OutOfMemory(f"out of memory{where}", fix="run `dwqc validate` for the size "
                           "estimate, then fewer monitored nodes, outputs.nodes: monitored, a "
                           "longer time.control_step or a shorter time.duration (or more RAM)")
    if not isinstance(exc, OSError) or exc.errno not in _KNOWN:
        return None
    what, fix = _KNOWN[exc.errno]
    path = exc.filename if exc.filename is not None else None
    if exc.filename2 is not None and exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
        path = exc.filename2
    if path is None and current_stage():
        path = f"(while {current_stage()})"
    return ResourceError(what, file=printable(path) if path is not None else None, fix=fix)
