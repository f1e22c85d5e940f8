"""A controller defined in this very test file (:class:`WorstNodeStep`) runs through a scenario
file (``controller: {type: python, object: "<this file>:WorstNodeStep"}``), ``dwqc_cli.run``,
``dwqc simulate``, ``dwqc report`` and the CI gate ``dwqc batch --require`` with no change to
dwqc: the same KPIs, baselines and pass/fail as a built-in controller.

This module is also loaded by dwqc as the controller's module (in batch worker processes
too), so its top level imports only what any process has: no ``conftest``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydantic import BaseModel, Field

HERE = Path(__file__).resolve()
INP = HERE.parent.parent / "inp" / "thesis_benchmark.inp"


class WorstNodeStep:
    """Every booster one ``step`` up while the lowest reading is below the band's centre, one
    down while it is above: a rule on the worst monitored node, NaN readings ignored."""

    label = "worst-node step (test file)"

    class Settings(BaseModel):
        step: float = Field(0.01, gt=0, description="mg/L per control step")

    def __init__(self, scenario, network, inputs, step: float):
        mon = scenario.monitored_ids
        self.mid = np.array([(scenario.band_of(n).low + scenario.band_of(n).high) / 2
                             for n in mon])
        self.step = step
        self.u = np.array([b.initial for b in scenario.boosters], dtype=float)
        self.stats = {"worst_node_moves": 0}

    def make_step(self, time_s, measurements):
        y = np.asarray(measurements.chlorine, dtype=float) - self.mid
        if np.isfinite(y).any():
            self.u += self.step * (1.0 if np.nanmin(y) < 0 else -1.0)
            self.stats["worst_node_moves"] += 1
        return self.u


SCENARIO = """\
network: {inp}
name: own_rule
time: {{duration: 6h, control_step: 5 min}}
band: [0.25, 0.35]
boosters:
  - {{node: 2, type: SETPOINT, u_min: 0.0, u_max: 0.6, initial: 0.3}}
  - {{node: 5, type: SETPOINT, u_min: 0.0, u_max: 0.6, initial: 0.3}}
monitored: [3, 4, 6, 7]
evaluation: {{start: 2h, end: 6h}}
controller:
  type: python
  object: "{obj}"
  settings: {{step: 0.01}}
outputs: {{report: false}}
"""


def test_a_controller_from_a_test_file_runs_through_run_report_and_the_ci_gate(tmp_path):
    from typer.testing import CliRunner

    import dwqc_cli
    from dwqc_cli.cli import app

    path = tmp_path / "own_rule.yaml"
    path.write_text(SCENARIO.format(inp=INP, obj=f"{HERE}:WorstNodeStep"))
    cli = CliRunner()

    # dwqc_cli.run: the KPIs, the constant-dosing yardstick and the uncontrolled baseline
    res = dwqc_cli.run(path)
    k = res.kpis
    assert k["controller"] == "python" and k["controller_label"] == "worst-node step (test file)"
    steps = len(res.record.times) - 1
    assert k["solver"]["worst_node_moves"] == steps and k["solver"]["external_clipped_steps"] == 0
    u = res.record.injection[:-1]
    assert np.ptp(u[:, 0]) >= 0.01 and np.all((u >= 0.0) & (u <= 0.6))   # it moved, in bounds
    assert 0.0 <= k["in_band_fraction_overall"] <= 1.0
    assert set(k["constant_dosing"]) >= {"in_band_fraction_overall", "chlorine_injected_kg"}
    assert res.baseline is not None

    # dwqc simulate + dwqc report: the run directory and the report, as for any controller
    run = tmp_path / "run"
    r = cli.invoke(app, ["simulate", "--scenario", str(path), "--out", str(run)])
    assert r.exit_code == 0, r.output
    saved = json.loads((run / "kpis.json").read_text())
    assert saved["in_band_fraction_overall"] == k["in_band_fraction_overall"]   # deterministic
    html = tmp_path / "own.html"
    r = cli.invoke(app, ["report", str(run), "--out", str(html)])
    assert r.exit_code == 0, r.output
    text = html.read_text()
    assert "worst-node step (test file)" in text and "own_rule" in text

    # dwqc batch --require: the gate passes at the run's own value and fails just above it
    share = k["in_band_fraction_overall"]
    junit = tmp_path / "junit.xml"
    r = cli.invoke(app, ["batch", str(path), "--out", str(tmp_path / "b1"), "--workers", "1",
                         "--no-report", "-q", "--require",
                         f"in_band_fraction_overall>={share - 1e-9}", "--junit", str(junit)])
    assert r.exit_code == 0, r.output
    assert "<failure" not in junit.read_text()
    r = cli.invoke(app, ["batch", str(path), "--out", str(tmp_path / "b2"), "--workers", "1",
                         "--no-report", "-q", "--require",
                         f"in_band_fraction_overall>={share + 1e-3}", "--junit", str(junit)])
    assert r.exit_code == 1, r.output
    assert "requirement missed" in r.output and "<failure" in junit.read_text()


def test_the_protocol_is_public_and_documented():
    """``dwqc_cli.Controller`` and the measurements it receives are exported, with numpydoc
    that states the contract (parameters, returns, units), and the guide exists."""
    import dwqc_cli
    from dwqc_cli.plant import Measurements

    assert dwqc_cli.Measurements is Measurements
    doc = dwqc_cli.Controller.make_step.__doc__
    for what in ("Parameters", "Returns", "time_s", "measurements", "mg/L", "booster_ids",
                 "monitored_ids"):
        assert what in doc, what
    assert "drives_boosters" in dwqc_cli.Controller.__doc__
    guide = (HERE.parent.parent / "docs" / "own_controller.md").read_text()
    assert "make_step" in guide and "type: python" in guide
