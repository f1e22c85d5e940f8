"""The CI gate: ``dwqc batch ... --require KPI>=X --junit FILE``."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from dwqc_cli.batch.expand import BatchError
from dwqc_cli.batch.gate import Requirement, check, gate_kpis, junit_xml, parse_requirement
from dwqc_cli.cli import app

ROOT = Path(__file__).resolve().parent.parent
BASE = str(ROOT / "scenarios" / "normal_base.yaml")
# two 3 h runs with constant boosters, booster 2 held at 0.05 or at 0.5 mg/L: their in-band
# shares differ
GRID = ["--grid", "time.duration=3h", "--grid", "evaluation.start=1h",
        "--grid", "evaluation.end=3h", "--grid", "boosters.0.initial=0.05,0.5"]


@pytest.mark.parametrize("text, want", [
    ("in_band_fraction_overall>=0.99", Requirement("in_band_fraction_overall", ">=", 0.99)),
    (" chlorine_min_mg_L > 0.2 ", Requirement("chlorine_min_mg_L", ">", 0.2)),
    ("in_band_fraction_overall>=99%", Requirement("in_band_fraction_overall", ">=", 0.99)),
    ("solver_infeasible_steps<=1e2", Requirement("solver_infeasible_steps", "<=", 100.0)),
])
def test_requirements_parse(text, want):
    assert parse_requirement(text) == want


@pytest.mark.parametrize("text, words", [
    ("in_band_fraction_overall=>0.99", "expected KPI<op>NUMBER"),
    ("in_band_fraction_overall>=", "expected KPI<op>NUMBER"),
    ("in_band>=0.9", "unknown KPI 'in_band'"),
    ("in_band_fraction_overal>=0.9", "did you mean 'in_band_fraction_overall'"),
])
def test_bad_requirements_are_one_line(text, words):
    with pytest.raises(BatchError) as exc:
        parse_requirement(text)
    assert words in exc.value.one_line() and "\n" not in exc.value.one_line()


def test_every_gate_kpi_is_a_summary_column():
    from dwqc_cli.batch.execute import kpi_columns
    assert gate_kpis() == sorted(kpi_columns({"solver": {}}))


def test_check_and_junit_of_rows():
    rows = [{"run_id": "a", "scenario": "s", "status": "ok", "in_band_fraction_overall": 0.995,
             "wall_s": 1.0},
            {"run_id": "b", "scenario": "s", "status": "ok", "in_band_fraction_overall": 0.95,
             "wall_s": 2.0},
            {"run_id": "c", "scenario": "s", "status": "ok", "in_band_fraction_overall": None},
            {"run_id": "d", "scenario": "s", "status": "failed", "error": "PlantError: x <y>"}]
    req = [parse_requirement("in_band_fraction_overall>=0.99")]
    verdicts = check(rows, req)
    assert [v.passed for v in verdicts] == [True, False, False, False]
    root = ET.fromstring(junit_xml(verdicts, req))
    suite = root.find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("4", "2", "1")
    cases = {c.get("name"): c for c in suite.findall("testcase")}
    assert list(cases["a"]) == []
    assert cases["b"].find("failure").get("message") == \
        "in_band_fraction_overall = 0.95, required >= 0.99"
    assert "no value" in cases["c"].find("failure").get("message")
    assert cases["d"].find("error").get("message") == "PlantError: x <y>"


def test_batch_gate_exits_1_on_a_miss_with_a_junit_failure_and_0_when_met(tmp_path):
    runner = CliRunner()
    out = tmp_path / "batch"
    junit = tmp_path / "junit.xml"
    first = runner.invoke(app, ["batch", BASE, *GRID, "--out", str(out), "--workers", "1",
                                "--no-report", "-q", "--require", "in_band_fraction_overall>=0",
                                "--junit", str(junit)])
    assert first.exit_code == 0, first.output
    df = pd.read_parquet(out / "summary.parquet")
    assert len(df) == 2 and set(df["status"]) == {"ok"}
    shares = sorted(df["in_band_fraction_overall"])
    assert shares[0] < shares[-1]
    cases = ET.parse(junit).getroot().find("testsuite").findall("testcase")
    assert len(cases) == 2 and all(list(c) == [] for c in cases)

    # a threshold between the runs' shares: the runs below it fail the gate (the batch is
    # complete, so this re-run only checks)
    threshold = (shares[0] + shares[-1]) / 2
    below = [r for r in df.to_dict("records") if r["in_band_fraction_overall"] < threshold]
    second = runner.invoke(app, ["batch", BASE, *GRID, "--out", str(out), "--workers", "1",
                                 "--no-report", "-q", "--require",
                                 f"in_band_fraction_overall>={threshold:.6f}",
                                 "--require", "chlorine_injected_kg>0", "--junit", str(junit)])
    assert second.exit_code == 1, second.output
    assert "requirement missed" in second.output
    for r in below:
        assert r["run_id"] in second.output
    suite = ET.parse(junit).getroot().find("testsuite")
    failed = {c.get("name"): c.find("failure") for c in suite.findall("testcase")
              if c.find("failure") is not None}
    assert set(failed) == {r["run_id"] for r in below}
    for r in below:
        msg = failed[r["run_id"]].get("message")
        assert msg.startswith("in_band_fraction_overall = ")
        assert msg.endswith(f"required >= {float(f'{threshold:.6f}'):g}")
        assert f"{r['in_band_fraction_overall']:.6g}" in msg


def test_bad_require_exits_2_before_running(tmp_path):
    r = CliRunner().invoke(app, ["batch", BASE, "--out", str(tmp_path / "b"),
                                 "--require", "in_band_fraction_overall=>0.99"])
    assert r.exit_code == 2
    assert "expected KPI<op>NUMBER" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "b").exists()


from hypothesis import given, strategies as st  # noqa: E402


@given(kpi=st.sampled_from(gate_kpis()), op=st.sampled_from([">=", "<=", ">", "<", "==", "!="]),
       x=st.floats(-1e6, 1e6, allow_nan=False), spaces=st.sampled_from(["", " ", "  "]))
def test_a_written_requirement_reads_back(kpi, op, x, spaces):
    req = parse_requirement(f"{spaces}{kpi}{spaces}{op}{spaces}{x!r}{spaces}")
    assert (req.kpi, req.op, req.threshold) == (kpi, op, x)
    assert parse_requirement(str(req)) == Requirement(kpi, op, float(f"{x:g}"))


@given(st.text(max_size=40))
def test_any_text_either_parses_or_is_a_one_line_batch_error(text):
    try:
        req = parse_requirement(text)
    except BatchError as exc:
        assert "\n" not in exc.one_line()
    else:
        assert req.kpi in gate_kpis()


def test_summary_carries_the_constant_dosing_yardstick():
    """Every row of summary.parquet has the run's constant-dosing yardstick beside its own
    KPIs (kpis.json ``constant_dosing``, the same plant), None where the run has none."""
    from dwqc_cli.batch.execute import kpi_columns
    row = kpi_columns({"in_band_fraction_overall": 0.97, "chlorine_injected_kg": 1.2,
                       "constant_dosing": {"in_band_fraction_overall": 0.93,
                                           "chlorine_injected_kg": 1.6}})
    assert row["constant_in_band_fraction_overall"] == 0.93
    assert row["constant_chlorine_injected_kg"] == 1.6
    assert kpi_columns({})["constant_in_band_fraction_overall"] is None
