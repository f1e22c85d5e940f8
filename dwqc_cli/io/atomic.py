"""Files that are never half-written: write to a temporary name in the same directory, fsync,
then ``os.replace`` (atomic on one file system)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parents created); returns ``path``. An OSError
    that names no file (a full disk while writing) is raised again naming ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o644)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        if isinstance(exc, OSError) and exc.filename is None:     # (a full disk on write)
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def pid_alive(pid: int) -> bool:
    """True when a process ``pid`` exists (or exists under another user)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def sweep_dead(parent: Path, prefix: str) -> list[Path]:
    """Remove the directories ``parent/<prefix><pid>-*`` (staging or old copies named after
    the process that made them) whose process is gone; a killed writer leaves nothing for
    ever. Links, files and live processes' directories are left alone. Returns what went."""
    import shutil

    removed = []
    for p in Path(parent).glob(f"{prefix}*"):
        head = p.name[len(prefix):].split("-", 1)[0]
        if not head.isdigit() or p.is_symlink() or not p.is_dir() or pid_alive(int(head)):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed
