"""Numbers in an .inp that are not finite (``1e309``, ``inf``, ``nan``) are refused on reading.

EPANET reads ``1e309`` as infinity and runs: every head, flow and chlorine value is then NaN,
and a run "succeeds" with nothing in band. :func:`nonfinite_line` finds the first data token of
an .inp that parses as a number but not as a finite one (IDs excepted: the first field of a
line, and both node fields of a link, are names), and :func:`check_finite` also checks every
value dwqc reads from the toolkit.
"""

from __future__ import annotations

import math
import re

import numpy as np

from dwqc_cli.errors import NetworkError

_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^[+-]?(inf|infinity|nan)$",
                     re.IGNORECASE)
_NAMES = {"[PIPES]": 3, "[PUMPS]": 3, "[VALVES]": 3}     # leading fields that are ids


def nonfinite_line(text: str) -> tuple[int, str, str] | None:
    """(1-based line, section, token) of the first non-finite number in ``text``, or None."""
    section = ""
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split(";", 1)[0].strip()
        if not line:
            continue
        if line.startswith("["):
            section = line.split()[0].upper()
            continue
        if section in ("[TITLE]", "[LABELS]", "[TAGS]", "[CONTROLS]", "[RULES]", "[OPTIONS]"):
            continue
        for tok in line.split()[_NAMES.get(section, 1):]:
            if _NUMBER.match(tok):
                try:
                    v = float(tok)
                except ValueError:
                    continue
                if not math.isfinite(v):
                    return n, section, tok
    return None


def check_finite(path, text: str, arrays: dict[str, np.ndarray]) -> None:
    """Raise :class:`NetworkError` naming the line (or the quantity) of the first number in the
    .inp ``path`` that is NaN or infinite."""
    hit = nonfinite_line(text)
    if hit is not None:
        n, section, tok = hit
        raise NetworkError(f"line {n}: {section} value {tok!r} is not a finite number",
                           file=str(path), field=f"line {n}", fix="give a finite value (EPANET would compute "
                           "NaN everywhere)")
    for name, a in arrays.items():
        a = np.asarray(a, dtype=float)
        if a.size and not np.isfinite(a).all():
            raise NetworkError(f"a {name} is not a finite number", file=str(path),
                               field=name, fix="give finite values in the .inp")
