"""The dwqc exception family.

Every error a user can cause is a :class:`DwqcError`; its ``str()`` is one line that names the
file, the field (or line) and the fix. The CLI prints that line and exits with ``exit_code``.
"""

from __future__ import annotations

import re

_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069]")


def printable(value: object) -> str:
    """``str(value)`` with every control character (C0 and C1, DEL, the Unicode line separators
    and bidirectional overrides; tabs and newlines kept) written as a Python escape (``\\x1b``,
    ``\\u202e``), so that a string from a file (an element id, a name, an excerpt) can never move
    the cursor, clear or recolour the terminal, or hide the rest of a message."""
    text = str(value)
    if not _CONTROL.search(text):
        return text
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


class DwqcError(Exception):
    """Base of all dwqc errors. ``exit_code`` is what the CLI returns."""

    exit_code = 2

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None,
                 fix: str | None = None):
        self.message = message
        self.file = file
        self.field = field
        self.fix = fix
        super().__init__(self.one_line())

    def one_line(self) -> str:
        parts = []
        if self.file:
            parts.append(str(self.file))
        if self.field:
            parts.append(str(self.field))
        head = ": ".join(parts)
        text = f"{head}: {self.message}" if head else self.message
        if self.fix:
            text += f" (fix: {self.fix})"
        return printable(" ".join(text.split()))


class ScenarioError(DwqcError, ValueError):
    """A scenario file is malformed or inconsistent with its network."""

    def __init__(self, message: str, *, problems: list[str] | None = None, **kw):
        self.problems = problems or []
        super().__init__(message, **kw)

    @classmethod
    def of(cls, problems: list[str], head: str = "") -> "ScenarioError":
        """One error for a list of problem lines: the first (after ``head``) and how many
        more; ``problems`` keeps them all (the CLI prints each)."""
        problems = [head + problems[0]] + list(problems[1:])
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        return cls(problems[0] + more, problems=problems)


class NetworkError(DwqcError, ValueError):
    """An EPANET input file is missing, corrupt, or lacks what a scenario needs."""


class PlantError(DwqcError, RuntimeError):
    """EPANET failed while simulating (names the element and the time)."""

    exit_code = 3


class SolverError(DwqcError, RuntimeError):
    """The QP solver failed in a way the soft constraints cannot absorb."""

    exit_code = 3


class NotBuiltError(DwqcError, NotImplementedError):
    """A stage the CLI lists but this version does not provide yet."""
