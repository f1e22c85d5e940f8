"""A hash of dwqc's own sources, for the on-disk caches' keys (identification, partition): a
changed design or estimator must never be served from the cache of the old one."""

from __future__ import annotations

import hashlib
from pathlib import Path


def sources_sha256(*subpackages: str) -> str:
    """sha256 over the names and bytes of the ``.py`` files of the given ``dwqc_cli``
    subpackages (e.g. ``"identify"``), in a fixed order."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for sub in subpackages:
        for f in sorted((root / sub).glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()
