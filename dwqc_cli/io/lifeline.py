"""Helper processes that never outlive dwqc, and temporary directories that never outlive them.

* :func:`die_with_parent` -- the initializer of every process-pool worker and forked child:
  the kernel kills it when its parent dies (Linux ``PR_SET_PDEATHSIG``), and a watchdog thread
  ends it when its parent changes (other systems, and a parent gone before the call). It also
  restores the default SIGTERM action (a fork inherits the CLI's handler, which raises
  KeyboardInterrupt -- never delivered to a worker blocked in a C call) and ignores SIGINT
  (Ctrl-C is the parent's to handle; it shuts the pool down).
* :func:`private_tmpdir` -- a temporary directory ``dwqc-batch-<pid>-*`` removed on every exit
  path: by a ``finally`` on errors, Ctrl-C and SIGTERM, and after ``kill -9`` by a small reaper
  process that waits on a pipe from this one (the pipe closes when this process dies however it
  dies) and then removes the directory. The next dwqc also sweeps dead processes' directories.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from dwqc_cli.io.atomic import sweep_dead

_PR_SET_PDEATHSIG = 1
WATCH_S = 0.25
"""How often the watchdog looks at the parent (seconds)."""


def _pdeathsig() -> None:
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


def die_with_parent(parent_pid: int | None = None) -> None:
    """Make this (child) process end when its parent ends (see the module docstring).
    ``parent_pid``: the parent's pid as the parent saw it (default: the current parent)."""
    expected = parent_pid if parent_pid is not None else os.getppid()
    with contextlib.suppress(ValueError, OSError):     # (not in the main thread)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _pdeathsig()
    if os.getppid() != expected:          # the parent died before the call
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(WATCH_S)
            if os.getppid() != expected:
                os._exit(1)

    threading.Thread(target=watch, name="dwqc-lifeline", daemon=True).start()


_REAPER = r"""
import shutil, sys, time
sys.stdin.buffer.read()            # EOF: the dwqc process ended, however it ended
for _ in range(20):                # its workers end with it (their own lifelines)
    shutil.rmtree(sys.argv[1], ignore_errors=True)
    time.sleep(0.25)
    import os
    if not os.path.exists(sys.argv[1]):
        break
"""

TMP_PREFIX = "dwqc-batch-"


@contextlib.contextmanager
def private_tmpdir(prefix: str = TMP_PREFIX):
    """A fresh directory ``<tmp>/<prefix><pid>-*`` (yielded as a Path), removed on every exit
    path (see the module docstring); dead processes' ones are swept first."""
    base = Path(tempfile.gettempdir())
    with contextlib.suppress(OSError):
        sweep_dead(base, prefix)
    path = Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-", dir=base))
    reaper = None
    with contextlib.suppress(OSError):
        reaper = subprocess.Popen([sys.executable, "-c", _REAPER, str(path)],
                                  stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, start_new_session=True,
                                  close_fds=True)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)
        if reaper is not None:
            with contextlib.suppress(OSError):
                reaper.stdin.close()
            with contextlib.suppress(subprocess.TimeoutExpired):
                reaper.wait(timeout=5)


@contextlib.contextmanager
def tmpdir_env(path: Path):
    """``TMPDIR`` (and :mod:`tempfile`'s cached default) pointed at ``path`` meanwhile, so that
    processes started meanwhile (Dask workers) put their temporary files there."""
    old_env, old_cache = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"] = str(path)
    try:
        yield path
    finally:
        if old_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old_env
        tempfile.tempdir = old_cache
