"""Reading what dwqc itself wrote, without trusting the file system it lies on.

A cache entry or a run directory can be tampered with (a link to ``/dev/zero`` or to another
user's file, a FIFO, a device, a symlinked subdirectory). These helpers never follow a link,
never block on a FIFO and never read more than a cap: :func:`read_capped` reads one regular file
(opened with ``O_NOFOLLOW | O_NONBLOCK``, checked with ``fstat`` on the opened descriptor, so a
file swapped for a link after the check is not followed either); :func:`walk_plain` lists a
directory tree and says what in it is not a plain file or directory; :func:`linked_ancestor`
finds a symlinked directory between a root and a path.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

_FLAGS = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) \
    | getattr(os, "O_CLOEXEC", 0)


class UnsafeFile(OSError):
    """A file that is not a regular file of at most the allowed size (or is a link)."""


def open_regular(path: str | Path) -> int:
    """A read-only descriptor of ``path`` when it is a regular file (not a link, FIFO, device
    or socket); raises :class:`UnsafeFile` otherwise, or the OSError of ``open``."""
    try:
        fd = os.open(path, _FLAGS)
    except OSError as exc:
        if exc.errno in (getattr(os, "ELOOP", 40), getattr(os, "EMLINK", 31)):
            raise UnsafeFile(exc.errno, "is a symbolic link", str(path)) from None
        raise
    try:
        st = os.fstat(fd)
    except OSError:
        os.close(fd)
        raise
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise UnsafeFile(0, "is not a regular file", str(path))
    return fd


def read_capped(path: str | Path, max_bytes: int) -> bytes:
    """The bytes of the regular file ``path`` (see :func:`open_regular`), at most ``max_bytes``
    of them; raises :class:`UnsafeFile` when it is larger, a link or not a regular file."""
    fd = open_regular(path)
    with os.fdopen(fd, "rb") as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise UnsafeFile(0, f"is larger than {max_bytes} bytes", str(path))
    return data


def walk_plain(directory: str | Path) -> tuple[dict[str, Path], list[str]]:
    """(regular files under ``directory`` as relative posix path -> path, the relative paths
    of everything that is neither a regular file nor a plain directory: links, FIFOs, devices,
    sockets). Links are never followed, into directories either."""
    root = Path(directory)
    files: dict[str, Path] = {}
    odd: list[str] = []
    todo = [root]
    while todo:
        d = todo.pop()
        try:
            entries = sorted(os.scandir(d), key=lambda e: e.name)
        except OSError:
            odd.append(d.relative_to(root).as_posix())
            continue
        for e in entries:
            rel = Path(e.path).relative_to(root).as_posix()
            if e.is_symlink():
                odd.append(rel)
            elif e.is_dir(follow_symlinks=False):
                todo.append(Path(e.path))
            elif e.is_file(follow_symlinks=False):
                files[rel] = Path(e.path)
            else:
                odd.append(rel)
    return dict(sorted(files.items())), sorted(odd)


def linked_ancestor(path: str | Path, root_name: str) -> Path | None:
    """The first symbolic link among ``path`` and its ancestors up to the nearest one named
    ``root_name`` (e.g. ``.dwqc-cache``; that one included), or None. Without such an
    ancestor only ``path`` and its parent are checked."""
    p = Path(os.path.abspath(path))
    chain = [p, *p.parents]
    stop = next((i for i, q in enumerate(chain) if q.name == root_name), 1)
    for q in chain[: stop + 1]:
        if q.is_symlink():
            return q
    return None
