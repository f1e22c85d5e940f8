"""A verified on-disk cache: key -> a directory of data files, never code.

One key scheme for every cache (:func:`make_key`: sha256 of the canonical JSON of everything a
result depends on). An entry is a directory ``ROOT/<key>/`` holding its data files and
:data:`ENTRY` (written last), which lists the sha256 of every file and the entry's key. On read
(:func:`open_entry`) the entry must list exactly the files present, each with its hash, under the
expected key; a missing, corrupt, partial or foreign entry is discarded with a one-line
:class:`CacheNotice` warning and the caller rebuilds it -- never fatal, never trusted. Entries
are written into a staging directory beside their place and renamed in (:func:`put_entry`), so
a killed writer leaves no entry at all. Callers store JSON and ``.npz`` (no pickle) only.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any, Callable

from dwqc_cli.io.atomic import atomic_write_text, sweep_dead

ENTRY = ".dwqc-entry.json"
FORMAT = 1


class CacheNotice(UserWarning):
    """A cache entry was discarded (corrupt, partial or foreign) and is being rebuilt."""


def make_key(relevant: dict[str, Any]) -> str:
    """The cache key of ``relevant`` (JSON-able; every input and source hash a result depends
    on): 32 hex digits of the sha256 of its canonical JSON."""
    blob = json.dumps(relevant, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()[:32]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _files(directory: Path) -> dict[str, Path]:
    """Regular files under ``directory`` (relative posix path -> path), ENTRY excluded."""
    out = {}
    for p in sorted(directory.rglob("*")):
        if p.is_symlink():
            out[p.relative_to(directory).as_posix()] = p      # never valid: fails the check
        elif p.is_file() and p.name != ENTRY:
            out[p.relative_to(directory).as_posix()] = p
    return out


def seal(directory: str | Path, key: str) -> Path:
    """Write ``directory``'s :data:`ENTRY` (hash of every file, and ``key``); returns it."""
    d = Path(directory)
    files = {rel: _sha256(p) for rel, p in _files(d).items()}
    return atomic_write_text(d / ENTRY, json.dumps({"format": FORMAT, "key": key,
                                                    "files": files}, indent=1, sort_keys=True) + "\n")


def check_entry(directory: str | Path, key: str) -> str | None:
    """None when ``directory`` is a whole entry for ``key``; else what is wrong with it."""
    d = Path(directory)
    if d.is_symlink() or not d.is_dir():
        return "not a directory"
    try:
        meta = json.loads((d / ENTRY).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return f"no {ENTRY} (partial or foreign entry)"
    except (OSError, ValueError) as exc:
        return f"unreadable {ENTRY} ({type(exc).__name__})"
    if not isinstance(meta, dict) or meta.get("format") != FORMAT \
            or not isinstance(meta.get("files"), dict):
        return f"{ENTRY} is not a dwqc cache entry"
    if meta.get("key") != key:
        return "it was written for another key"
    present = _files(d)
    if set(present) != set(meta["files"]):
        return "its files differ from the ones it lists"
    for rel, p in present.items():
        if p.is_symlink():
            return f"{rel} is a link"
        try:
            if _sha256(p) != meta["files"][rel]:
                return f"{rel} does not match its hash"
        except OSError as exc:
            return f"{rel} unreadable ({exc.strerror or exc})"
    return None


def discard(directory: str | Path, reason: str) -> None:
    """Remove a bad entry with a one-line :class:`CacheNotice`."""
    d = Path(directory)
    warnings.warn(CacheNotice(f"cache entry {d} {reason}: discarded, rebuilding it"),
                  stacklevel=3)
    with contextlib.suppress(OSError):
        if d.is_symlink() or d.is_file():
            d.unlink()
        else:
            shutil.rmtree(d, ignore_errors=True)


def open_entry(directory: str | Path, key: str) -> Path | None:
    """``directory`` when it is a whole, verified entry for ``key``; None when absent or bad
    (a bad one is discarded with a notice)."""
    d = Path(directory)
    if not d.exists() and not d.is_symlink():
        return None
    reason = check_entry(d, key)
    if reason is None:
        return d
    discard(d, reason)
    return None


def _sweep(parent: Path, name: str) -> None:
    sweep_dead(parent, f".{name}.partial-")


def put_entry(directory: str | Path, key: str, write: Callable[[Path], None]) -> Path | None:
    """Build an entry: ``write(staging_dir)`` writes its files, then it is sealed and renamed to
    ``directory`` (replacing an old entry). Returns ``directory``, or None when the cache cannot
    be written (read-only tree): a run still works, just without the cache."""
    d = Path(directory)
    try:
        d.parent.mkdir(parents=True, exist_ok=True)
        _sweep(d.parent, d.name)
        staging = Path(tempfile.mkdtemp(prefix=f".{d.name}.partial-{os.getpid()}-", dir=d.parent))
        os.chmod(staging, 0o755)
    except OSError:
        return None
    try:
        write(staging)
        seal(staging, key)
        if d.exists() or d.is_symlink():
            old = d.parent / f".{d.name}.partial-{os.getpid()}-old"
            os.replace(d, old)
            shutil.rmtree(old, ignore_errors=True)
        os.replace(staging, d)
    except OSError:
        shutil.rmtree(staging, ignore_errors=True)
        return d if check_entry(d, key) is None else None    # another process won the race
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return d
