"""Strict JSON for every file dwqc writes: no bare ``NaN`` or ``Infinity`` (which RFC 8259
parsers, ``jq`` and browsers reject).

:func:`strict_json` turns every non-finite float (Python or NumPy) into ``null`` -- "no value",
e.g. a KPI of a window with no steps -- converts NumPy scalars and arrays to plain numbers and
lists, and then dumps with ``allow_nan=False`` so that nothing non-finite can slip through.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


def plain(obj: Any) -> Any:
    """``obj`` with NumPy values made plain and non-finite floats made None (recursively)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted((plain(v) for v in obj), key=repr)
    if isinstance(obj, Path):
        return str(obj)
    try:
        import numpy as np
    except ImportError:      # pragma: no cover - numpy is a dependency
        np = None
    if np is not None:
        if isinstance(obj, np.ndarray):
            return plain(obj.tolist())
        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return plain(float(obj))
    return str(obj)


def strict_json(obj: Any, **kw: Any) -> str:
    """``json.dumps`` of :func:`plain` ``(obj)`` with ``allow_nan=False`` (``kw``: indent,
    sort_keys, separators)."""
    return json.dumps(plain(obj), allow_nan=False, **kw)
