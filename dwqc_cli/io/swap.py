"""Replacing a directory by another with no instant at which both are lost.

Two renames replace ``TARGET`` by a complete staging directory: ``TARGET -> .NAME.old-PID``,
then ``staging -> TARGET``. Between them neither is under the name, so the swap is journalled
and serialised:

1. the swapper holds an exclusive ``flock`` on the target's parent directory (no lock file is
   left beside the runs) from before the first rename until after the journal is gone, so two
   commits into one target never interleave (the second waits, up to :data:`LOCK_WAIT_S`,
   then gets a one-line error). Commits into other targets of the same parent take turns
   too; each holds it only for its renames. Where the file system has no ``flock`` (some
   network mounts) the swap goes on unlocked;
2. before the first rename it writes the journal ``.NAME.swap-PID`` (atomically, fsynced),
   which names the old copy and the staging directory;
3. the renames, then the journal is removed, then the old copy.

Recovery (:func:`recover`, run under the lock by every later writer of the target before it
sweeps dead processes' directories) reads each journal of a dead process: when ``TARGET`` is
missing, the old copy is renamed back (the old run is restored); when it is present, the swap
finished and the old copy is dropped. So at every instant the old run or the new one is under
its name, or the journal says how the next writer puts the old one back: a kill between the
renames loses nothing. An ``.old-PID`` without a journal belongs to a swap that finished.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from pathlib import Path

from dwqc_cli.errors import ScenarioError
from dwqc_cli.io.atomic import atomic_write_text, pid_alive
from dwqc_cli.io.safefile import read_capped

LOCK_WAIT_S = 120.0
"""Longest wait for another process's commit into the same target."""


def _names(target: Path) -> tuple[Path, str]:
    return target.parent, target.name


@contextlib.contextmanager
def target_lock(target: Path, wait_s: float | None = None):
    """Hold the exclusive ``flock`` of ``target``'s parent directory (see the module
    docstring); wait for another holder up to ``wait_s`` seconds (default
    :data:`LOCK_WAIT_S`), then raise :class:`ScenarioError` naming the target and the fix."""
    import fcntl

    wait_s = LOCK_WAIT_S if wait_s is None else wait_s

    parent, _ = _names(target)
    fd = os.open(parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
                 | getattr(os, "O_CLOEXEC", 0))
    try:
        t0 = time.monotonic()
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() - t0 > wait_s:
                    raise ScenarioError(
                        f"another dwqc process has been writing this run directory for more "
                        f"than {wait_s:g} s", file=str(target),
                        fix="wait for the other run to finish, or give another --out") from None
                time.sleep(0.02)
            except OSError:         # no flock on this file system: unlocked, as before
                break
        yield
    finally:
        os.close(fd)          # releases the lock


def _journal(target: Path, pid: int) -> Path:
    parent, name = _names(target)
    return parent / f".{name}.swap-{pid}"


def swap_in(staging: Path, target: Path) -> Path:
    """Replace ``target`` by ``staging`` (see the module docstring); the caller holds
    :func:`target_lock`. Returns ``target``."""
    pid = os.getpid()
    parent, name = _names(target)
    old = parent / f".{name}.old-{pid}"
    journal = _journal(target, pid)
    had_old = target.exists() or target.is_symlink()
    if had_old:
        atomic_write_text(journal, f"{old.name}\n{staging.name}\n")
        os.replace(target, old)
    os.replace(staging, target)
    if had_old:
        os.remove(journal)
        _fsync_dir(parent)
        shutil.rmtree(old, ignore_errors=True)
    return target


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def recover(target: Path) -> list[str]:
    """Finish or undo the swaps into ``target`` whose process died (see the module docstring);
    the caller holds :func:`target_lock`. Returns what was done, one line each."""
    parent, name = _names(target)
    done: list[str] = []
    prefix = f".{name}.swap-"
    for j in sorted(parent.glob(f"{prefix}*")):
        head = j.name[len(prefix):]
        if not head.isdigit() or pid_alive(int(head)) and int(head) != os.getpid():
            continue
        try:
            old_name = read_capped(j, 4096).decode("utf-8").splitlines()[0]
        except (OSError, ValueError, IndexError):
            old_name = f".{name}.old-{head}"
        old = parent / old_name
        if not old_name.startswith(f".{name}.old-") or "/" in old_name:
            old = parent / f".{name}.old-{head}"
        if not (target.exists() or target.is_symlink()) and old.is_dir() and not old.is_symlink():
            os.replace(old, target)
            done.append(f"restored the previous run into {target} (a commit was interrupted)")
        elif old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        with contextlib.suppress(FileNotFoundError):
            os.remove(j)
    if done:
        _fsync_dir(parent)
    return done

