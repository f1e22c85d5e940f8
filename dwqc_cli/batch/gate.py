"""A CI gate on a batch: KPI requirements per run, and a JUnit XML report of them.

``dwqc batch FILES... --require "in_band_fraction_overall>=0.99" --junit results.xml`` runs
the whole batch, then checks every run's row of ``summary.parquet`` against each requirement:
a run passes when its status is ``ok`` and every requirement holds. The JUnit file has one
``<testcase>`` per run (``classname`` the scenario, ``name`` the run id); a miss is a
``<failure>`` naming the KPI, its value and the threshold, a failed run an ``<error>``. GitHub
Actions, GitLab and Jenkins display it.
"""

from __future__ import annotations

import math
import operator
import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence
from xml.sax.saxutils import escape, quoteattr

from dwqc_cli.batch.execute import kpi_columns
from dwqc_cli.batch.expand import BatchError

OPS: dict[str, Callable[[float, float], bool]] = {
    ">=": operator.ge, "<=": operator.le, ">": operator.gt, "<": operator.lt,
    "==": operator.eq, "!=": operator.ne}
_REQ = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_.]*)\s*(>=|<=|==|!=|>|<)\s*([-+]?(?:\d+\.?\d*|\.\d+)"
                  r"(?:[eE][-+]?\d+)?)\s*(%?)\s*$")


def gate_kpis() -> list[str]:
    """The KPI names a requirement may use: the numeric columns of summary.parquet."""
    return sorted(kpi_columns({}))


@dataclass(frozen=True)
class Requirement:
    """``kpi op threshold``, e.g. in_band_fraction_overall >= 0.99 (shares are 0..1; a
    threshold written with % is divided by 100)."""

    kpi: str
    op: str
    threshold: float

    def holds(self, value: Any) -> bool:
        return _number(value) is not None and OPS[self.op](float(value), self.threshold)

    def __str__(self) -> str:
        return f"{self.kpi}{self.op}{self.threshold:g}"


def _number(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def parse_requirement(text: str) -> Requirement:
    """``"in_band_fraction_overall>=0.99"`` -> Requirement; a bad one raises BatchError
    (one line, exit 2) naming the accepted form and, for an unknown KPI, the known ones."""
    m = _REQ.match(text or "")
    if not m:
        raise BatchError(f"--require '{text}': expected KPI<op>NUMBER",
                         fix="e.g. --require \"in_band_fraction_overall>=0.99\" (op: >=, <=, >, "
                             "<, ==, !=)")
    kpi, op, number, pct = m.groups()
    known = gate_kpis()
    if kpi not in known:
        import difflib
        close = difflib.get_close_matches(kpi, known, n=1)
        raise BatchError(f"--require '{text}': unknown KPI '{kpi}'",
                         fix=(f"did you mean '{close[0]}'? " if close else "")
                         + "KPIs: " + ", ".join(known))
    return Requirement(kpi, op, float(number) / (100.0 if pct else 1.0))


def parse_requirements(texts: Iterable[str]) -> list[Requirement]:
    return [parse_requirement(t) for t in texts]


@dataclass(frozen=True)
class Verdict:
    """One run against the requirements: ``misses`` (requirement, value) and, for a run that
    did not complete, ``error``."""

    run_id: str
    scenario: str
    status: str
    misses: tuple[tuple[Requirement, Any], ...]
    error: str | None
    wall_s: float | None

    @property
    def passed(self) -> bool:
        return self.status == "ok" and not self.misses


def check(rows: Sequence[dict[str, Any]], requirements: Sequence[Requirement]) -> list[Verdict]:
    """Every run (a summary row) against ``requirements``."""
    out = []
    for r in rows:
        status = str(r.get("status"))
        misses = tuple((q, r.get(q.kpi)) for q in requirements
                       if status == "ok" and not q.holds(r.get(q.kpi)))
        err = None if status == "ok" else str(r.get("error") or f"run {status}")
        out.append(Verdict(run_id=str(r.get("run_id")), scenario=str(r.get("scenario")),
                           status=status, misses=misses, error=err,
                           wall_s=_number(r.get("wall_s"))))
    return out


def miss_text(req: Requirement, value: Any) -> str:
    v = _number(value)
    got = "no value" if v is None else f"{v:.6g}"
    return f"{req.kpi} = {got}, required {req.op} {req.threshold:g}"


def junit_xml(verdicts: Sequence[Verdict], requirements: Sequence[Requirement],
              suite: str = "dwqc batch") -> str:
    """JUnit XML: one testsuite, one testcase per run."""
    failures = sum(1 for v in verdicts if v.status == "ok" and v.misses)
    errors = sum(1 for v in verdicts if v.status != "ok")
    total = sum(v.wall_s or 0.0 for v in verdicts)
    req_text = "; ".join(str(q) for q in requirements) or "runs complete"
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f"<testsuites name={quoteattr(suite)} tests=\"{len(verdicts)}\" "
             f"failures=\"{failures}\" errors=\"{errors}\" time=\"{total:.3f}\">",
             f"  <testsuite name={quoteattr(suite)} tests=\"{len(verdicts)}\" "
             f"failures=\"{failures}\" errors=\"{errors}\" time=\"{total:.3f}\">",
             f"    <properties><property name=\"requirements\" value={quoteattr(req_text)}/>"
             "</properties>"]
    for v in verdicts:
        head = (f"    <testcase classname={quoteattr(v.scenario)} name={quoteattr(v.run_id)} "
                f"time=\"{(v.wall_s or 0.0):.3f}\"")
        if v.passed:
            lines.append(head + "/>")
            continue
        lines.append(head + ">")
        if v.status != "ok":
            lines.append(f"      <error message={quoteattr(v.error or v.status)} "
                         f"type={quoteattr(v.status)}>{escape(v.error or '')}</error>")
        else:
            msgs = [miss_text(q, val) for q, val in v.misses]
            lines.append(f"      <failure message={quoteattr('; '.join(msgs))} "
                         f"type=\"requirement\">{escape(chr(10).join(msgs))}</failure>")
        lines.append("    </testcase>")
    lines += ["  </testsuite>", "</testsuites>", ""]
    return "\n".join(lines)
