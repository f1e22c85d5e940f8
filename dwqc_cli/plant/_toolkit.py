"""Thin, checked access to the EPANET toolkit (``owa-epanet``).

This package (``dwqc_cli.plant``) is the only place in dwqc that imports ``epanet``. Errors
come out of the toolkit as bare ``Exception('Error 203: ...')`` and warnings as
``Warning('WARNING')``; :func:`call` turns both into dwqc errors that name what was being done.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import re
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

import epanet.toolkit as en

from dwqc_cli.errors import NetworkError, PlantError
from dwqc_cli.io.atomic import pid_alive

_CODE = re.compile(r"Error\s+(\d+)")


def version() -> str:
    """EPANET version as 'major.minor.patch' (20305 -> '2.3.5')."""
    v = int(en.getversion())
    return f"{v // 10000}.{(v // 100) % 100}.{v % 100}"


def error_code(exc: BaseException) -> int | None:
    m = _CODE.search(str(exc))
    return int(m.group(1)) if m else None


def call(fn: Callable[..., Any], *args: Any, what: str = "", at: float | None = None,
         warn: list[str] | None = None) -> Any:
    """Call toolkit ``fn``; raise :class:`PlantError` naming ``what`` and the time ``at`` (s).

    EPANET warnings (hydraulics unbalanced, negative pressures, ...) are appended to ``warn``
    instead of raised, when given."""
    try:
        return fn(*args)
    except Warning as w:  # EPANET raises Warning('WARNING') for codes 1-6
        if warn is not None:
            warn.append(f"{what or fn.__name__} at t={at:g} s: EPANET warning {w}" if at is not None
                        else f"{what or fn.__name__}: EPANET warning {w}")
            return None
        return None
    except Exception as exc:  # noqa: BLE001 - the toolkit raises plain Exception
        when = f" at t={at:g} s ({at / 3600:.2f} h)" if at is not None else ""
        raise PlantError(f"EPANET failed{when} while {what or fn.__name__}: {exc}",
                         fix="check the network and the scenario's faults at that time") from exc


class ArrayReader:
    """Reads a node or link property for all elements into a NumPy view, without Python loops."""

    def __init__(self, ph: Any, count: int, nodes: bool):
        self._ph = ph
        self._n = count
        self._buf = en.doubleArray(max(count, 1))
        self._view = np.ctypeslib.as_array((ctypes.c_double * max(count, 1)).from_address(
            int(self._buf.this)))[:count]
        self._get = en.getnodevalues if nodes else en.getlinkvalues

    def __call__(self, prop: int) -> np.ndarray:
        self._get(self._ph, prop, self._buf)
        return self._view.copy()


TMP_PREFIX = "dwqc-epanet-"
_swept = {"pid": None}


def _remove_own_temp_dirs(pid: int, root: str) -> None:
    """At exit: this process's EPANET directories that a signal kept :func:`open_project`
    from removing (one landing between ``mkdtemp`` and its ``try``). Not in forked children."""
    if os.getpid() != pid:
        return
    for p in Path(root).glob(f"{TMP_PREFIX}{pid}-*"):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)


def sweep_temp_dirs(root: str | Path | None = None) -> list[Path]:
    """Remove the EPANET temp directories (``dwqc-epanet-<pid>-*``) of processes that are gone
    (killed runs), and ones of an older dwqc without a pid that are over a day old. Returns
    what was removed. Only this user's directories are touched."""
    root = Path(root or tempfile.gettempdir())
    removed = []
    uid = os.getuid() if hasattr(os, "getuid") else None
    for p in root.glob(f"{TMP_PREFIX}*"):
        try:
            st = p.lstat()
        except OSError:
            continue
        if p.is_symlink() or not p.is_dir() or (uid is not None and st.st_uid != uid):
            continue
        head = p.name[len(TMP_PREFIX):].split("-", 1)[0]
        if head.isdigit():
            dead = not pid_alive(int(head))
        else:
            dead = time.time() - st.st_mtime > 86400
        if dead:
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


@contextlib.contextmanager
def open_project(inp: str | Path) -> Iterator[Any]:
    """Open ``inp`` in a fresh EPANET project with private report/output files (so parallel runs
    never collide) in ``$TMPDIR/dwqc-epanet-<pid>-*``; always closes and deletes the project and
    removes the directory (on errors and Ctrl-C/SIGTERM too). The first project of a process
    sweeps the directories of dead processes."""
    inp = Path(inp)
    if not inp.is_file():
        raise NetworkError("network file not found", file=str(inp),
                           fix="check 'network:' in the scenario (relative to the scenario file)")
    if _swept["pid"] != os.getpid():
        _swept["pid"] = os.getpid()
        with contextlib.suppress(OSError):
            sweep_temp_dirs()
        atexit.register(_remove_own_temp_dirs, os.getpid(), tempfile.gettempdir())
    tmpdir = tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{os.getpid()}-")
    rpt = os.path.join(tmpdir, "run.rpt")
    out = os.path.join(tmpdir, "run.out")
    ph = en.createproject()
    opened = False
    try:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    en.open(ph, str(inp), rpt, out)
                except Warning:
                    pass
            opened = True
        except Exception as exc:  # noqa: BLE001
            detail = ""
            with contextlib.suppress(Exception):
                en.close(ph)
                opened = False
            with contextlib.suppress(OSError):
                lines = [ln.strip() for ln in Path(rpt).read_text(errors="replace").splitlines()
                         if ln.strip().startswith("Error")]
                if lines:
                    detail = " — " + lines[0]
            raise NetworkError(f"EPANET cannot read it ({exc}){detail}", file=str(inp),
                               fix="open the file in EPANET and correct the reported section") from None
        if en.getcount(ph, en.NODECOUNT) == 0 or en.getcount(ph, en.LINKCOUNT) == 0:
            raise NetworkError("no nodes or links: not an EPANET input file", file=str(inp),
                               fix="give a valid EPANET .inp file")
        yield ph
    finally:
        try:            # (a Ctrl-C / SIGTERM landing in close still removes the directory)
            with contextlib.suppress(Exception):
                if opened:
                    en.close(ph)
            with contextlib.suppress(Exception):
                en.deleteproject(ph)
        finally:
            shutil.rmtree(tmpdir, ignore_errors=True)
