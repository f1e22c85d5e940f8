"""Measurement files: what a SCADA historian exports, read into one tidy frame.

A measurements file (CSV, Parquet or JSON lines; by its extension) has one row per reading:

    time      clock time: ISO 8601 (``2025-05-01T10:05:00``, with or without a zone) or
              seconds since the advisor's start (a number)
    element   the .inp id of a node or link
    quantity  ``chlorine`` (node, mg/L), ``flow`` (link), ``level`` (tank), ``status``
              (pump/valve/pipe: open/closed or 1/0) or ``injection`` (booster: what it applied)
    value     a number (status: open/closed/1/0)
    unit      mg/L, ppm, ug/L; the flow units of EPANET (GPM, LPS, MGD, CMH, ...); ft or m;
              empty for status

Rows that cannot be read (an unknown unit, a value that is not a number) are kept with
``ok = False`` and a reason, so the step can name them: bad data is expected, not exceptional.
A file that lacks a column or cannot be parsed at all is an error (one line, exit 2).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from dwqc_cli.errors import DwqcError

COLUMNS = ("time", "element", "quantity", "value", "unit")
QUANTITIES = ("chlorine", "flow", "level", "status", "injection")

# flow units -> m3/s
FLOW_M3S = {"CFS": 0.0283168466, "GPM": 6.30901964e-5, "MGD": 0.0438126364,
            "IMGD": 0.0526167, "AFD": 0.0142764102, "LPS": 1e-3, "LPM": 1e-3 / 60,
            "MLD": 1e3 / 86400, "CMH": 1 / 3600, "CMD": 1 / 86400, "CMS": 1.0}
_FLOW_ALIASES = {"L/S": "LPS", "L/MIN": "LPM", "M3/H": "CMH", "M3/D": "CMD", "M3/S": "CMS",
                 "FT3/S": "CFS", "GAL/MIN": "GPM"}
_CHLORINE = {"MG/L": 1.0, "PPM": 1.0, "UG/L": 1e-3, "µG/L": 1e-3}
_LENGTH_M = {"FT": 0.3048, "M": 1.0}
_STATUS = {"open": 1.0, "closed": 0.0, "1": 1.0, "0": 0.0, "1.0": 1.0, "0.0": 0.0,
           "on": 1.0, "off": 0.0}


class MeasurementError(DwqcError, ValueError):
    """A measurements file that cannot be read at all (a missing column, not a table)."""


def read_table(path: str | Path) -> pd.DataFrame:
    """The raw rows of a measurements file (CSV, Parquet, JSON lines), every column as read.
    Floats in CSV are read exactly (round-trip precision)."""
    p = Path(path)
    suffix = p.suffix.lower()
    try:
        if suffix == ".parquet":
            df = pd.read_parquet(p)
        elif suffix in (".jsonl", ".ndjson", ".json"):
            rows = [json.loads(line) for line in p.read_text(encoding="utf-8").splitlines()
                    if line.strip()]
            df = pd.DataFrame(rows, columns=list(COLUMNS) if not rows else None)
        elif suffix in (".csv", ".txt"):
            df = pd.read_csv(p, dtype={"element": str, "quantity": str, "unit": str,
                                       "value": str, "time": str}, keep_default_na=False)
        else:
            raise MeasurementError(f"unknown file type '{suffix}'", file=str(p),
                                   fix="give a .csv, .parquet or .jsonl file")
    except MeasurementError:
        raise
    except FileNotFoundError:
        raise MeasurementError("no such file", file=str(p), fix="check the path") from None
    except (ValueError, OSError) as exc:
        raise MeasurementError(f"cannot read it as a table ({type(exc).__name__}: "
                               f"{str(exc).splitlines()[0] if str(exc) else ''})", file=str(p),
                               fix="one row per reading: time, element, quantity, value, unit"
                               ) from None
    if df.empty and not len(df.columns):
        df = pd.DataFrame(columns=list(COLUMNS))
    missing = [c for c in COLUMNS if c not in df.columns and c != "unit"]
    if missing:
        raise MeasurementError(f"no column(s) {', '.join(missing)}", file=str(p),
                               field=missing[0],
                               fix="one row per reading: time, element, quantity, value, unit")
    if "unit" not in df.columns:
        df["unit"] = ""
    return df[list(COLUMNS)].reset_index(drop=True)


def parse_time(value, epoch: pd.Timestamp | None) -> tuple[float | None, pd.Timestamp | None]:
    """(seconds since ``epoch``, the clock time) of one time cell; numbers are seconds since
    the start (no clock time). (None, None) when it cannot be read."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        v = float(value)
        return (v, None) if math.isfinite(v) else (None, None)
    text = str(value).strip()
    if not text:
        return None, None
    try:
        v = float(text)
        return (v, None) if math.isfinite(v) else (None, None)
    except ValueError:
        pass
    try:
        ts = pd.Timestamp(text)
    except (ValueError, TypeError):
        return None, None
    if ts is pd.NaT:
        return None, None
    if ts.tzinfo is not None:
        ts = ts.tz_convert("UTC").tz_localize(None)
    if epoch is None:
        return None, ts
    return (ts - epoch).total_seconds(), ts


def _number(value) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    text = str(value).strip()
    if not text or text.lower() in ("nan", "null", "none", "na"):
        return float("nan")
    try:
        return float(text)
    except ValueError:
        return None


def to_network_units(quantity: str, value, unit: str, flow_units: str, si: bool
                     ) -> tuple[float | None, str]:
    """(value in dwqc's units, '' or why not): chlorine mg/L, flow the network's flow units,
    level ft (US) or m (SI), status 1/0, injection as given (mg/L; MASS boosters mg/min)."""
    u = (unit or "").strip()
    if quantity == "status":
        key = str(value).strip().lower()
        if key in _STATUS:
            return _STATUS[key], ""
        return None, f"status {str(value)!r} is not open/closed/1/0"
    x = _number(value)
    if x is None:
        return None, f"value {str(value)[:40]!r} is not a number"
    if quantity == "chlorine":
        f = _CHLORINE.get(u.upper() or "MG/L")
        return (x * f, "") if f is not None else (None, f"chlorine unit {u!r} (use mg/L)")
    if quantity == "flow":
        key = _FLOW_ALIASES.get(u.upper(), u.upper()) or flow_units
        if key not in FLOW_M3S:
            return None, f"flow unit {u!r} (use {flow_units} or another EPANET flow unit)"
        return x * FLOW_M3S[key] / FLOW_M3S[flow_units], ""
    if quantity == "level":
        key = u.upper() or ("M" if si else "FT")
        if key not in _LENGTH_M:
            return None, f"level unit {u!r} (use ft or m)"
        return x * _LENGTH_M[key] / _LENGTH_M["M" if si else "FT"], ""
    if quantity == "injection":
        return x, ""
    return None, f"quantity {quantity!r} (use {', '.join(QUANTITIES)})"


def tidy(raw: pd.DataFrame, epoch: pd.Timestamp | None, flow_units: str, si: bool
         ) -> pd.DataFrame:
    """The rows of ``raw`` as (time_s, clock, element, quantity, value, ok, why, row), in
    file order, values in dwqc's units. Clock times become seconds since ``epoch``; with
    ``epoch`` None their ``time_s`` stays NaN until :func:`with_epoch` sets it."""
    out = []
    for i, r in enumerate(raw.itertuples(index=False)):
        t, clock = parse_time(r.time, epoch)
        q = str(r.quantity).strip().lower()
        el = str(r.element).strip()
        why = ""
        val = float("nan")
        if t is None and clock is None:
            why = f"time {str(r.time)[:40]!r} is not a clock time or seconds"
        elif not el:
            why = "no element id"
        else:
            v, why = to_network_units(q, r.value, "" if r.unit is None else str(r.unit),
                                      flow_units, si)
            if v is not None:
                val = v
        out.append((t if t is not None else float("nan"), clock, el, q, val, not why, why, i))
    df = pd.DataFrame(out, columns=["time_s", "clock", "element", "quantity", "value", "ok",
                                    "why", "row"])
    # typed even when empty (a batch that did not come): boolean masks stay masks
    return df.astype({"time_s": float, "value": float, "ok": bool, "row": "int64"})


def with_epoch(df: pd.DataFrame, epoch: pd.Timestamp) -> pd.DataFrame:
    """``df`` (from :func:`tidy`) with the clock times' ``time_s`` counted from ``epoch``."""
    df = df.copy()
    has = df["clock"].notna()
    if has.any():
        df.loc[has, "time_s"] = [(c - epoch).total_seconds() for c in df.loc[has, "clock"]]
    return df
