"""The advisor's state directory: an event log, verified on every read.

``DIR/state.json`` (the head) names the format and version, the scenario the state belongs to
(the sha256 of its resolved form and of its .inp), the clock time of step 0 and how many
steps are committed, with the sha256 of the last one. ``DIR/steps/<k>.json`` holds step k: the
validated inputs the controller was given, what it answered and the set-points emitted, the
sensor tracker after the step, and the sha256 of all that chained to the step before. The
controller is rebuilt by replaying the log (deterministic: the same inputs give the same
set-points, bit for bit), so nothing but plain data is stored: no pickle, no code.

Every file is written atomically (temporary name, fsync, rename). A step file is written
before the head that commits it; a kill between the two leaves an uncommitted file that the
next call overwrites. ``DIR/.lock`` is held (``flock``) for the whole of a call, so two calls
on one directory run one after the other; the lock dies with its process, so a killed call
never leaves it held.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Iterator

from dwqc_cli._version import __version__
from dwqc_cli.errors import DwqcError
from dwqc_cli.io.atomic import atomic_write_text

STATE_FORMAT = "dwqc-advise-state"
STATE_VERSION = 1
HEAD = "state.json"


class StateError(DwqcError, ValueError):
    """A state directory that is foreign, older, for another scenario, corrupt or busy."""


def clean(obj: Any) -> Any:
    """``obj`` with NaN/inf as None and NumPy scalars/arrays as plain lists (JSON-safe)."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return clean(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def canonical(obj: Any) -> str:
    """The one JSON text of ``obj`` whose sha256 is its checksum (floats written exactly)."""
    return json.dumps(clean(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class StateStore:
    """One state directory. ``identity``: what the state belongs to (scenario name and
    sha256s, control step), checked against the head on every call."""

    def __init__(self, root: str | Path, identity: dict):
        self.root = Path(root)
        self.identity = clean(identity)

    # -- lock ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def locked(self, timeout_s: float = 120.0) -> Iterator[None]:
        """Hold ``DIR/.lock`` for the block; waits up to ``timeout_s`` for another call."""
        self._check_dir()
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            t_end = time.monotonic() + timeout_s
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError as exc:
                    if exc.errno not in (errno.EAGAIN, errno.EACCES):
                        raise
                    if time.monotonic() >= t_end:
                        raise StateError(
                            f"another dwqc advise has held the state for over {timeout_s:g} s",
                            file=str(self.root), fix="wait for it to finish, or check that no "
                            "advise process hangs on this directory") from None
                    time.sleep(0.05)
            yield
        finally:
            os.close(fd)

    def _check_dir(self) -> None:
        if self.root.exists() and not self.root.is_dir():
            raise StateError("is not a directory", file=str(self.root),
                             fix="give --state a directory (new or one dwqc advise made)")
        if self.root.is_dir() and not (self.root / HEAD).exists():
            others = [p.name for p in self.root.iterdir() if p.name != ".lock"]
            if others:
                raise StateError("is not a dwqc advise state directory (it has other files, "
                                 "no state.json)", file=str(self.root),
                                 fix="give --state a new or empty directory")

    # -- head ------------------------------------------------------------------------------
    def head(self) -> dict | None:
        """The head, checked (format, version, scenario); None for a new directory."""
        p = self.root / HEAD
        if not p.exists():
            return None
        try:
            head = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise StateError("state.json is not readable JSON", file=str(p),
                             fix="restore the directory from a copy, or start a new --state "
                             "directory") from None
        if not isinstance(head, dict) or head.get("format") != STATE_FORMAT:
            raise StateError("is not a dwqc advise state (foreign format)", file=str(p),
                             fix="give --state a new directory")
        v = head.get("version")
        if v != STATE_VERSION:
            raise StateError(
                f"state version {v}, this dwqc ({__version__}) reads version {STATE_VERSION}"
                + (" (an older dwqc wrote it)" if isinstance(v, int) and v < STATE_VERSION
                   else " (a newer dwqc wrote it)"), file=str(p),
                fix="start a new --state directory (or use the dwqc that wrote it)")
        mine, theirs = self.identity, head.get("identity", {})
        for key in sorted(set(mine) | set(theirs)):
            if mine.get(key) != theirs.get(key):
                raise StateError(
                    f"the state belongs to another scenario or network ({key}: "
                    f"{str(theirs.get(key))[:16]} here, {str(mine.get(key))[:16]} now)",
                    file=str(p), fix="give --state a new directory for this scenario")
        return head

    def new_head(self, epoch: str | None) -> dict:
        return {"format": STATE_FORMAT, "version": STATE_VERSION, "dwqc_version": __version__,
                "identity": self.identity, "epoch": epoch, "n_steps": 0, "last_sha256": ""}

    # -- steps -----------------------------------------------------------------------------
    def _step_path(self, k: int) -> Path:
        return self.root / "steps" / f"{k:08d}.json"

    def steps(self, head: dict | None) -> list[dict]:
        """The committed steps' bodies, each verified (checksum, chain, index)."""
        if head is None:
            return []
        out, prev = [], ""
        for k in range(int(head.get("n_steps", 0))):
            p = self._step_path(k)
            try:
                doc = json.loads(p.read_text(encoding="utf-8"))
                body, digest = doc["body"], doc["sha256"]
            except (OSError, ValueError, KeyError, TypeError):
                raise StateError(f"step {k} is missing or unreadable", file=str(p),
                                 fix="restore the directory from a copy, or start a new "
                                 "--state directory") from None
            if doc.get("prev_sha256") != prev or sha256(prev + canonical(body)) != digest \
                    or body.get("step") != k:
                raise StateError(f"step {k} fails its checksum (changed after it was written)",
                                 file=str(p), fix="restore the directory from a copy, or "
                                 "start a new --state directory")
            out.append(body)
            prev = digest
        if prev != head.get("last_sha256", ""):
            raise StateError("the head's checksum does not match the last step",
                             file=str(self.root / HEAD), fix="restore the directory from a "
                             "copy, or start a new --state directory")
        return out

    def commit(self, head: dict, body: dict) -> dict:
        """Write step ``body`` (its ``step`` = head's n_steps), then the head that commits
        it; returns the new head."""
        k = int(head["n_steps"])
        if body.get("step") != k:
            raise ValueError(f"step {body.get('step')} committed as step {k}")
        prev = head.get("last_sha256", "")
        text = canonical(body)
        digest = sha256(prev + text)
        atomic_write_text(self._step_path(k), json.dumps(
            {"format": STATE_FORMAT, "version": STATE_VERSION, "prev_sha256": prev,
             "sha256": digest, "body": json.loads(text)}, separators=(",", ":")) + "\n")
        new = {**head, "n_steps": k + 1, "last_sha256": digest}
        atomic_write_text(self.root / HEAD, json.dumps(new, indent=1, sort_keys=True) + "\n")
        return new

    def append_audit(self, line: dict) -> None:
        """One line of ``DIR/audit.jsonl`` (a partial last line of a killed call is cut)."""
        p = self.root / "audit.jsonl"
        with open(p, "a+b") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            if size:
                fh.seek(size - 1)
                if fh.read(1) != b"\n":
                    fh.seek(0)
                    data = fh.read()
                    fh.truncate(data.rfind(b"\n") + 1)
            fh.seek(0, os.SEEK_END)
            fh.write((canonical(line) + "\n").encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())
