"""Plain data <-> JSON + NumPy arrays, for caches that must never hold code.

:func:`encode` turns nested dataclasses, dicts, lists, tuples, sets, paths, scalars and NumPy
arrays (numeric dtypes only) into a JSON-able tree plus a list of arrays (saved as ``.npz``
without pickle). :func:`decode` rebuilds it, creating only the dataclasses named in ``allowed``;
anything else in the data is a :class:`CodecError`. Objects given in ``refs`` (e.g. the network
the caller already has) are stored by name and substituted on decode. A float that is not
finite is stored as ``{"$float": "nan" | "inf" | "-inf"}``, so the JSON is strict (RFC 8259: no
bare ``NaN``) and still round-trips exactly.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import zipfile
from pathlib import Path, PurePath
from typing import Any

import numpy as np


class CodecError(ValueError):
    """The data does not describe an allowed object."""


def encode(obj: Any, refs: dict[str, Any] | None = None) -> tuple[Any, list[np.ndarray]]:
    """(JSON-able tree, arrays) of ``obj``; ``refs`` maps names to objects stored by name."""
    by_id = {id(v): k for k, v in (refs or {}).items()}
    arrays: list[np.ndarray] = []

    def enc(o: Any) -> Any:
        if id(o) in by_id:
            return {"$ref": by_id[id(o)]}
        if o is None or isinstance(o, (bool, str)):
            return o
        if isinstance(o, (int, np.integer)) and not isinstance(o, np.bool_):
            return int(o)
        if isinstance(o, (float, np.floating)):
            f = float(o)
            return f if math.isfinite(f) else {"$float": repr(f)}
        if isinstance(o, np.bool_):
            return bool(o)
        if isinstance(o, np.ndarray):
            if o.dtype.kind not in "biufc":
                raise CodecError(f"array of dtype {o.dtype} cannot be stored")
            arrays.append(o)
            return {"$array": len(arrays) - 1}
        if isinstance(o, PurePath):
            return {"$path": str(o)}
        if isinstance(o, tuple):
            return {"$tuple": [enc(v) for v in o]}
        if isinstance(o, (set, frozenset)):
            return {"$set": [enc(v) for v in sorted(o, key=repr)]}
        if isinstance(o, list):
            return [enc(v) for v in o]
        if isinstance(o, dict):
            return {"$dict": [[enc(k), enc(v)] for k, v in o.items()]}
        if dataclasses.is_dataclass(o) and not isinstance(o, type):
            cls = type(o)
            return {"$class": f"{cls.__module__}.{cls.__qualname__}",
                    "fields": {f.name: enc(getattr(o, f.name)) for f in dataclasses.fields(o)}}
        raise CodecError(f"{type(o).__name__} cannot be stored")

    return enc(obj), arrays


def decode(tree: Any, arrays: list[np.ndarray], allowed: dict[str, type],
           refs: dict[str, Any] | None = None) -> Any:
    """Rebuild what :func:`encode` stored; only dataclasses in ``allowed`` (by
    ``module.qualname``) are created."""
    refs = refs or {}

    def dec(t: Any) -> Any:
        if t is None or isinstance(t, (bool, int, float, str)):
            return t
        if isinstance(t, list):
            return [dec(v) for v in t]
        # what encode writes: one tagged key, or a class's {"$class", "fields"}
        if not isinstance(t, dict) or not (len(t) == 1 or set(t) == {"$class", "fields"}):
            raise CodecError("unexpected value in the data")
        if "$ref" in t:
            if t["$ref"] not in refs:
                raise CodecError(f"unknown reference {t['$ref']!r}")
            return refs[t["$ref"]]
        if "$array" in t:
            k = t["$array"]
            if not isinstance(k, int) or not 0 <= k < len(arrays):
                raise CodecError("array index out of range")
            return arrays[k]
        if "$float" in t:
            if t["$float"] not in _NONFINITE:
                raise CodecError("unexpected value in the data")
            return float(t["$float"])
        if "$path" in t:
            if not isinstance(t["$path"], str):
                raise CodecError("unexpected value in the data")
            return Path(t["$path"])
        if "$tuple" in t:
            return tuple(dec(v) for v in _items(t["$tuple"]))
        if "$set" in t:
            return {_hashable(dec(v)) for v in _items(t["$set"])}
        if "$dict" in t:
            pairs = _items(t["$dict"])
            if not all(isinstance(p, list) and len(p) == 2 for p in pairs):
                raise CodecError("unexpected value in the data")
            return {_hashable(dec(k)): dec(v) for k, v in pairs}
        if "$class" in t:
            cls = allowed.get(t["$class"])
            if cls is None or not isinstance(t.get("fields"), dict):
                raise CodecError(f"class {str(t['$class'])[:80]!r} is not allowed here")
            fields = {f.name: f for f in dataclasses.fields(cls)}
            if set(t["fields"]) != set(fields):
                raise CodecError(f"fields of {cls.__name__} do not match")
            values = {k: dec(v) for k, v in t["fields"].items()}
            obj = cls(**{k: v for k, v in values.items() if fields[k].init})
            for k, v in values.items():
                if not fields[k].init:
                    object.__setattr__(obj, k, v)
            return obj
        raise CodecError("unexpected value in the data")

    try:
        return dec(tree)
    except TypeError:           # e.g. an unhashable key, a class's rejected field values
        raise CodecError("unexpected value in the data") from None
    except RecursionError:      # nesting no cache of dwqc's has
        raise CodecError("data nested too deep") from None


_NONFINITE = ("nan", "inf", "-inf")


def _items(v: Any) -> list:
    """The list a ``$tuple``, ``$set`` or ``$dict`` entry holds (anything else is refused)."""
    if not isinstance(v, list):
        raise CodecError("unexpected value in the data")
    return v


def _hashable(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(_hashable(x) for x in v)
    if isinstance(v, dict):
        raise CodecError("unexpected value in the data")
    return v


def dumps(obj: Any, refs: dict[str, Any] | None = None) -> tuple[bytes, bytes]:
    """(JSON bytes, .npz bytes) of ``obj``."""
    tree, arrays = encode(obj, refs)
    buf = io.BytesIO()
    np.savez(buf, **{f"a{k}": a for k, a in enumerate(arrays)})
    return (json.dumps(tree, separators=(",", ":"), allow_nan=False).encode("utf-8"),
            buf.getvalue())


def loads(text: bytes, npz: bytes, allowed: dict[str, type],
          refs: dict[str, Any] | None = None) -> Any:
    """Inverse of :func:`dumps` (arrays read without pickle)."""
    try:
        tree = json.loads(text.decode("utf-8"))
        with np.load(io.BytesIO(npz), allow_pickle=False) as z:
            arrays = [z[f"a{k}"] for k in range(len(z.files))]
    except (ValueError, OSError, KeyError, EOFError, RecursionError,
            zipfile.BadZipFile) as exc:
        raise CodecError(f"unreadable data ({type(exc).__name__})") from None
    return decode(tree, arrays, allowed, refs)
