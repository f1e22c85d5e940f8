"""Time values in scenario files.

A time is a number of seconds, or a string: ``"10:00"`` (h:mm), ``"10:00:30"`` (h:mm:ss),
``"10h"``, ``"5 min"``, ``"90s"``, ``"2d"``. Everything inside dwqc is seconds (float).
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any

from pydantic import BeforeValidator, PlainSerializer, WithJsonSchema

_UNITS = {
    "s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0,
    "m": 60.0, "min": 60.0, "mins": 60.0, "minute": 60.0, "minutes": 60.0,
    "h": 3600.0, "hr": 3600.0, "hrs": 3600.0, "hour": 3600.0, "hours": 3600.0,
    "d": 86400.0, "day": 86400.0, "days": 86400.0,
}
_NUM_UNIT = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([a-zA-Z]+)?\s*$")
_CLOCK = re.compile(r"^\s*([0-9]+):([0-5]?[0-9])(?::([0-5]?[0-9](?:\.[0-9]+)?))?\s*$")


def parse_seconds(value: Any) -> float:
    """Parse a scenario time into seconds; raises ``ValueError`` with the accepted forms."""
    if isinstance(value, bool):
        raise ValueError("a time must be seconds or a string like '10:00', '5 min', '48h'")
    if isinstance(value, (int, float)):
        seconds = float(value)
    elif isinstance(value, str):
        m = _CLOCK.match(value)
        if m:
            h, mnt, s = m.groups()
            seconds = int(h) * 3600.0 + int(mnt) * 60.0 + (float(s) if s else 0.0)
        else:
            m = _NUM_UNIT.match(value)
            if not m and _NUM_UNIT.match(value.strip().lstrip("-")):
                raise ValueError(f"time {value!r} is negative: a time is a duration or a "
                                 "clock time from the run's start, never below 0")
            if not m:
                raise ValueError(
                    f"cannot read time {value!r}: use seconds or '10:00', '5 min', '48h', '2d'")
            number, unit = m.groups()
            factor = 1.0 if unit is None else _UNITS.get(unit.lower())
            if factor is None:
                raise ValueError(f"unknown time unit {unit!r} in {value!r}: use s, min, h or d")
            seconds = float(number) * factor
    else:
        raise ValueError("a time must be seconds or a string like '10:00', '5 min', '48h'")
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"time {value!r} must be a finite, non-negative duration")
    return seconds


def clock_hm(seconds: float) -> str:
    """A time as a user writes it in a scenario: 50400 -> '14:00' (hours past 24 run on)."""
    return f"{int(seconds // 3600):02d}:{int(seconds % 3600 // 60):02d}"


def clock_text(seconds: float) -> str:
    """A time as a user writes it, with its seconds: '14:00 (50400 s)'."""
    return f"{clock_hm(seconds)} ({seconds:g} s)"


def _serialize(seconds: float) -> float | int:
    return int(seconds) if float(seconds).is_integer() else seconds


Seconds = Annotated[
    float,
    BeforeValidator(parse_seconds),
    PlainSerializer(_serialize, return_type=float),
    WithJsonSchema({
        "anyOf": [
            {"type": "number", "minimum": 0},
            {"type": "string",
             "pattern": r"^\s*([0-9]+:[0-5]?[0-9](:[0-5]?[0-9](\.[0-9]+)?)?|[0-9]*\.?[0-9]+\s*[a-zA-Z]*)\s*$"},
        ],
        "description": "seconds, or 'h:mm', 'h:mm:ss', '5 min', '10h', '2d'",
    }),
]


TIME_TOL_S = 1e-9     # s: two times this close are one instant (control-grid arithmetic)


def active_between(start: float, end: float | None, t: float) -> bool:
    """Whether something that starts at ``start`` and ends at ``end`` (None: never) is on at
    ``t``: ``start <= t < end``, all in s, with :data:`TIME_TOL_S` on both edges. The one
    fault-activity test (plant, sensors, supervisor, operational states)."""
    return start <= t + TIME_TOL_S and (end is None or t < end - TIME_TOL_S)
