"""Schema errors in a user's words: the message and the fix of each pydantic error.

- an unknown key gets a did-you-mean over the fields of the model the key belongs to (never
  the key itself): ``faults[0].mode`` on a pipe break suggests from PipeBreak's fields;
- an unknown ``type`` names the choices and the closest one ("unknown fault type
  'pipe_brake'; choose one of ... (did you mean 'pipe_break'?)"); so do other fixed choices;
- a time written as a bare number is read as seconds, with a note that names the field and
  the fix (``control_step: 10`` is 10 s, not 10 min);
- :func:`partial_data` drops what failed, so the network checks can still run on the rest and
  a file's problems are reported at once.
"""

from __future__ import annotations

import difflib
import re
import types
import typing
from typing import Any

from pydantic import BaseModel

from dwqc_cli.config.units import parse_seconds

UNION_WHAT = {"faults": "fault type", "controller": "controller type"}


def _unwrap(tp: Any) -> list[Any]:
    """The concrete types behind Annotated / Optional / Union."""
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _unwrap(typing.get_args(tp)[0])
    if origin is typing.Union or origin is types.UnionType:
        out: list[Any] = []
        for a in typing.get_args(tp):
            if a is not type(None):
                out.extend(_unwrap(a))
        return out
    return [tp]


def _tag_of(model: type) -> str | None:
    f = model.model_fields.get("type")
    if f is None:
        return None
    args = typing.get_args(f.annotation)
    return str(args[0]) if args else None


def model_at(root: type, loc: tuple[Any, ...]) -> type | None:
    """The pydantic model that holds the last key of ``loc`` (pydantic's raw location, union
    tags included: ``('faults', 0, 'pipe_break', 'mode')`` -> PipeBreak), or None."""
    cands: list[Any] = [root]
    for part in loc[:-1]:
        if isinstance(part, str) and ("function-" in part or "[" in part):
            continue
        nxt: list[Any] = []
        tagged = [c for c in cands if isinstance(c, type) and issubclass(c, BaseModel)
                  and _tag_of(c) == part]
        if tagged:
            cands = tagged
            continue
        for c in cands:
            if isinstance(c, type) and issubclass(c, BaseModel):
                f = c.model_fields.get(str(part))
                if f is not None:
                    nxt.extend(_unwrap(f.annotation))
            elif typing.get_origin(c) in (list, tuple) and isinstance(part, int):
                nxt.extend(_unwrap(typing.get_args(c)[0]))
            elif typing.get_origin(c) is dict and isinstance(part, str):
                nxt.extend(_unwrap(typing.get_args(c)[-1]))
        cands = nxt
        if not cands:
            return None
    models = [c for c in cands if isinstance(c, type) and issubclass(c, BaseModel)]
    return models[0] if len(models) == 1 else None


def did_you_mean(key: str, choices: list[str]) -> str | None:
    """The closest of ``choices`` to ``key`` (never ``key`` itself), or None."""
    close = difflib.get_close_matches(str(key), [c for c in choices if c != key], n=1)
    return close[0] if close else None


def unknown_key_fix(root: type, raw_loc: tuple[Any, ...]) -> str:
    key = str(raw_loc[-1]) if raw_loc else ""
    model = model_at(root, raw_loc)
    names = sorted(model.model_fields) if model is not None else []
    close = did_you_mean(key, names)
    if close:
        return f"did you mean '{close}'?"
    if names:
        return f"remove the key; the keys here are {', '.join(names)}"
    return "remove the key or check its spelling (see schemas/scenario.schema.json)"


def _tags(text: str) -> list[str]:
    return [t.strip().strip("'\"") for t in text.replace(" or ", ", ").split(",") if t.strip()]


def message_and_fix(err: dict[str, Any], loc: tuple[Any, ...]) -> tuple[str, str] | None:
    """(message, fix) for the errors this module words itself (union tags, fixed choices);
    None for the rest."""
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    what = UNION_WHAT.get(str(loc[0]) if loc else "", "type")
    if kind == "union_tag_invalid":
        tags = _tags(str(ctx.get("expected_tags", "")))
        tag = str(ctx.get("tag", ""))
        close = did_you_mean(tag, tags)
        msg = (f"unknown {what} {tag!r}; choose one of {', '.join(tags)}"
               + (f" (did you mean {close!r}?)" if close else ""))
        return msg, (f"write type: {close}" if close else "use one of the listed types")
    if kind == "union_tag_not_found":
        model = {"faults": "a fault", "controller": "the controller"}.get(
            str(loc[0]) if loc else "", "this mapping")
        return f"{model} needs 'type'", "add type: (see schemas/scenario.schema.json)"
    if kind == "value_error":
        return _split_fix(str(err.get("msg", "")).removeprefix("Value error, "))
    if kind == "literal_error":
        tags = _tags(str(ctx.get("expected", "")))
        given = err.get("input")
        if isinstance(given, bool):     # YAML 1.1 reads off/on/no/yes as booleans
            word = [t for t in tags if t.lower() in ("off", "on", "no", "yes", "false", "true")]
            return (f"YAML read the value as {str(given).lower()} (off/on/no/yes are booleans "
                    f"there), not one of {', '.join(tags)}",
                    f"quote it: '{word[0]}'" if word else f"choose one of {', '.join(tags)}")
        close = did_you_mean(str(given), tags) if isinstance(given, str) else None
        msg = (f"{given!r} is not one of {', '.join(tags)}"
               + (f" (did you mean {close!r}?)" if close else ""))
        return msg, (f"write {close}" if close else f"choose one of {', '.join(tags)}")
    return None


FIX_WORDS = (": write ", "; write ", ": give ", "; give ", ": remove ", "; remove ")
"""Where a model's own ValueError text turns from what is wrong to what to do."""


def _split_fix(text: str) -> tuple[str, str] | None:
    """(message, fix) of a validator's text that ends in what to do ("...: write magnitude:
    0.05"); a text that says a field is needed gets "add '<field>'"; else None."""
    cut = max((text.rfind(w), w) for w in FIX_WORDS)
    if cut[0] > 0 and len(text[:cut[0]].split()) >= 5:     # not only the subject ("fault x")
        return text[:cut[0]], text[cut[0] + 2:]
    needed = re.search(r" needs '(\w+)'", text)
    if needed:
        return text, f"add {needed.group(1)}: ..."
    return None


# --------------------------------------------------------------------------- bare-number times

def _seconds_fields(model: type) -> dict[str, Any]:
    """Fields of ``model`` typed as a scenario time (``Seconds``), and the rest's types."""
    out = {}
    for name, f in model.model_fields.items():
        is_time = any(getattr(m, "func", None) is parse_seconds for m in f.metadata) or any(
            getattr(m, "func", None) is parse_seconds
            for a in typing.get_args(f.annotation) for m in getattr(a, "__metadata__", ()))
        out[name] = True if is_time else f.annotation
    return out


CLOCK_FIELDS = ("start", "end")
"""Time fields that are clock times (a fault's, the evaluation window's): ``10:00`` there is
ten o'clock. Every other time field is a length of time, where ``5:00`` (read h:mm, 5 h) may
have been meant as 5 min (m:ss, YAML 1.1's reading of it unquoted)."""

_HMM = re.compile(r"^\d+:\d{1,2}(:\d{1,2})?$")


def _as_read(seconds: float) -> str:
    """'3600 s (1 h)', '90 s (1.5 min)', '10 s'."""
    if seconds >= 3600:
        return f"{seconds:g} s ({seconds / 3600:g} h)"
    if seconds >= 60:
        return f"{seconds:g} s ({seconds / 60:g} min)"
    return f"{seconds:g} s"


def bare_time_notes(data: Any, root: type, file: str, where: str = "") -> list[str]:
    """Notes for times written as bare numbers (read as seconds): each names the field, the
    value read and the fix. Zero needs no unit."""
    notes: list[str] = []
    if not isinstance(data, dict):
        return notes
    model = root
    if "type" in data:
        for m in _unwrap(root):
            if isinstance(m, type) and issubclass(m, BaseModel) and _tag_of(m) == data["type"]:
                model = m
    if not (isinstance(model, type) and issubclass(model, BaseModel)):
        cands = [m for m in _unwrap(model) if isinstance(m, type) and issubclass(m, BaseModel)]
        if len(cands) != 1:
            return notes
        model = cands[0]
    fields = _seconds_fields(model)
    for key, value in data.items():
        spec = fields.get(key)
        field = f"{where}.{key}" if where else str(key)
        if spec is True:
            if isinstance(value, str) and key not in CLOCK_FIELDS and _HMM.match(value.strip()):
                h, mm = (int(x) for x in value.strip().split(":")[:2])
                as_h = f"{h} h" + (f" {mm} min" if mm else "")
                as_m = f"{h} min" + (f" {mm} s" if mm else "")
                notes.append(f"{file}: {field}: '{value}' is a length of time read as {as_h} "
                             f"(h:mm) (fix: write it with its unit: '{as_h}', or '{as_m}' if "
                             f"that was meant)")
            elif isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
                notes.append(f"{file}: {field}: {value:g} has no unit and is read as "
                             f"{_as_read(float(value))} (fix: write it with its unit: "
                             f"'{value:g} s'" + (f", or '{value:g} min' if minutes were meant"
                                                 if value < 600 else "") + ")")
        elif spec is not None and isinstance(value, dict):
            for sub in _unwrap(spec):
                if isinstance(sub, type) and issubclass(sub, BaseModel) or typing.get_origin(
                        sub) is typing.Union:
                    notes += bare_time_notes(value, spec, file, field)
                    break
        elif spec is not None and isinstance(value, list):
            items = [a for s in _unwrap(spec) for a in typing.get_args(s)[:1]]
            for k, item in enumerate(value):
                if items and isinstance(item, dict):
                    notes += bare_time_notes(item, items[0], file, f"{field}[{k}]")
    return notes


# --------------------------------------------------------------------------- partial scenario

SECTIONS_BY_ITEM = ("boosters", "monitored", "faults")


def partial_data(data: dict[str, Any], raw_locs: list[tuple[Any, ...]]) -> dict[str, Any] | None:
    """``data`` without what failed: a failing list item (a booster, a monitored node, a fault)
    is dropped, any other failing section falls back to its default; None when a field the
    network checks need (``network``) failed."""
    out = dict(data)
    drop: dict[str, set[int]] = {}
    for loc in raw_locs:
        if not loc:
            return None
        head = str(loc[0])
        if head == "network":
            return None
        if head in SECTIONS_BY_ITEM and len(loc) > 1 and isinstance(loc[1], int):
            drop.setdefault(head, set()).add(loc[1])
        else:
            out.pop(head, None)
    for head, idx in drop.items():
        if isinstance(out.get(head), list):
            out[head] = [x for k, x in enumerate(out[head]) if k not in idx]
    ctype = data.get("controller", {}).get("type") if isinstance(data.get("controller"),
                                                                  dict) else None
    if "controller" in data and "controller" not in out:
        if isinstance(ctype, str) and all(len(loc) > 1 and loc[0] == "controller" and
                                          loc[1] == ctype for loc in raw_locs
                                          if loc and loc[0] == "controller"):
            out["controller"] = {"type": ctype}     # its type stands; its settings failed
        elif isinstance(out.get("faults"), list):  # what sensor faults need is unknown
            out["faults"] = [f for f in out["faults"]
                             if not (isinstance(f, dict) and f.get("type") == "sensor_fault")]
    return out
