"""A verified on-disk cache: key -> a directory of data files, never code.

One key scheme for every cache (:func:`make_key`: sha256 of the canonical JSON of everything a
result depends on). An entry is a directory ``ROOT/<key>/`` holding its data files and
:data:`ENTRY` (written last), which lists the sha256 of every file and the entry's key. On read
(:func:`open_entry`) the entry must list exactly the files present, each with its hash, under the
expected key; a missing, corrupt, partial or foreign entry is discarded with a one-line
:class:`CacheNotice` warning and the caller rebuilds it -- never fatal, never trusted. Entries
are written into a staging directory beside their place and renamed in (:func:`put_entry`), so
a killed writer leaves no entry at all. Callers store JSON and ``.npz`` (no pickle) only.

Nothing outside the cache is ever read, deleted or written through it: an entry holding a link,
a FIFO or a device is bad (never opened), metadata reads are capped (:data:`MAX_ENTRY_BYTES`),
and a cache directory that is a symbolic link (anywhere from :data:`CACHE_ROOT` down) is neither
read nor changed. Arrays read back are checked against the shapes their reader expects
(:func:`check_shapes`): a mismatch is a discarded entry and a rebuild.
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
from dwqc_cli.io.safefile import UnsafeFile, linked_ancestor, open_regular, read_capped, walk_plain

ENTRY = ".dwqc-entry.json"
FORMAT = 1
CACHE_ROOT = ".dwqc-cache"
"""Name of the cache's root directory; no directory from it down to an entry may be a link."""
MAX_ENTRY_BYTES = 1 << 20
"""Largest :data:`ENTRY` file read (it lists a few hashes)."""


class CacheNotice(UserWarning):
    """A cache entry was discarded (corrupt, partial or foreign) and is being rebuilt."""


def make_key(relevant: dict[str, Any]) -> str:
    """The cache key of ``relevant`` (JSON-able; every input and source hash a result depends
    on): 32 hex digits of the sha256 of its canonical JSON."""
    blob = json.dumps(relevant, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()[:32]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with os.fdopen(open_regular(path), "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _files(directory: Path) -> dict[str, Path]:
    """Regular files under ``directory`` (relative posix path -> path), ENTRY excluded."""
    files, _ = walk_plain(directory)
    return {rel: p for rel, p in files.items() if rel != ENTRY}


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
    present, odd = walk_plain(d)
    if odd:     # links, FIFOs, devices: never read, never valid
        return f"{odd[0]} is not a regular file"
    try:
        meta = json.loads(read_capped(d / ENTRY, MAX_ENTRY_BYTES).decode("utf-8"))
    except FileNotFoundError:
        return f"no {ENTRY} (partial or foreign entry)"
    except UnsafeFile as exc:
        return f"{ENTRY} {exc.strerror}"
    except (OSError, ValueError) as exc:
        return f"unreadable {ENTRY} ({type(exc).__name__})"
    if not isinstance(meta, dict) or meta.get("format") != FORMAT \
            or not isinstance(meta.get("files"), dict):
        return f"{ENTRY} is not a dwqc cache entry"
    if meta.get("key") != key:
        return "it was written for another key"
    present.pop(ENTRY, None)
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
    """Remove a bad entry with a one-line :class:`CacheNotice` (an entry under a symlinked
    cache directory is left alone: dwqc never deletes through a link)."""
    d = Path(directory)
    if linked_ancestor(d.parent, CACHE_ROOT) is not None:
        _linked_notice(d)
        return
    warnings.warn(CacheNotice(f"cache entry {d} {reason}: discarded, rebuilding it"),
                  stacklevel=3)
    with contextlib.suppress(OSError):
        if d.is_symlink() or d.is_file():
            d.unlink()
        else:
            shutil.rmtree(d, ignore_errors=True)


def _linked_notice(d: Path) -> None:
    link = linked_ancestor(d.parent, CACHE_ROOT)
    warnings.warn(CacheNotice(f"cache directory {link} is a symbolic link: not used, not "
                              "changed (the run goes on without this cache; remove the link)"),
                  stacklevel=4)


def open_entry(directory: str | Path, key: str) -> Path | None:
    """``directory`` when it is a whole, verified entry for ``key``; None when absent or bad
    (a bad one is discarded with a notice). Under a symlinked cache directory nothing is read
    (a notice, None)."""
    d = Path(directory)
    if linked_ancestor(d.parent, CACHE_ROOT) is not None:
        _linked_notice(d)
        return None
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
    if linked_ancestor(d.parent, CACHE_ROOT) is not None:
        return None                 # never write through a link (open_entry gave the notice)
    try:
        d.parent.mkdir(parents=True, exist_ok=True)
        if linked_ancestor(d.parent, CACHE_ROOT) is not None:
            return None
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


def check_shapes(arrays, expected: dict[str, tuple]) -> None:
    """Raise ValueError (the caller discards the entry and rebuilds it) unless every array
    ``arrays[name]`` has the shape ``expected[name]`` (``None`` in a shape: any length)."""
    for name, shape in expected.items():
        got = tuple(np_shape(arrays[name]))
        if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
            raise ValueError(f"{name} has shape {got}, expected {shape}")


def np_shape(a) -> tuple:
    return tuple(getattr(a, "shape", ()))
