"""Controller types are registrations: a type from outside the package (tests/own/) runs
through a scenario file, ``dwqc_cli.run``, the KPIs, the report and ``dwqc batch --require``
without an edit to ``dwqc_cli/``; your own object runs through ``run(controller=obj)``; the
union's tags are derived, so an unknown type names the real choices."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import dwqc_cli
from dwqc_cli.cli import app
from dwqc_cli.config import load_scenario
from dwqc_cli.config.unions import controller_tags, fault_tags
from dwqc_cli.control import CONTROLLERS, needs
from dwqc_cli.errors import ScenarioError

from conftest import INP

OWN = Path(__file__).resolve().parent / "own"
SHORT = """\
network: {INP}
time: {{duration: 4h, control_step: 5 min}}
band: [0.2, 0.4]
boosters:
  - {{node: 2, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}}
  - {{node: 5, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}}
monitored: [3, 4, 6]
evaluation: {{start: 1h, end: 4h}}
controller: {controller}
outputs: {{report: false}}
"""


def _scenario(tmp_path: Path, controller: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(SHORT.format(INP=INP, controller=controller))
    return p


@pytest.fixture
def toy():
    sys.path.insert(0, str(OWN))
    try:
        import toy_controller
        yield toy_controller.register()
    finally:
        sys.path.remove(str(OWN))


def test_the_builtin_types_are_registrations_and_the_tags_derive_from_the_models():
    assert set(CONTROLLERS) >= {"none", "constant", "pi", "rfmpc", "clairvoyant", "python"}
    assert set(controller_tags()) >= set(CONTROLLERS) - {"toy"}
    assert "pipe_break" in fault_tags() and "sensor_fault" in fault_tags()
    assert CONTROLLERS["constant"].yardstick and not CONTROLLERS["rfmpc"].yardstick
    assert CONTROLLERS["pi"].label == "PI"


def test_a_type_registered_from_outside_runs_through_run_kpis_and_report(toy, tmp_path):
    path = _scenario(tmp_path, "{type: toy, gain: 0.8}")
    sc = load_scenario(path).scenario
    assert sc.controller.type == "toy" and sc.controller.gain == 0.8 and needs(sc) == set()
    res = dwqc_cli.run(path)
    k = res.kpis
    assert k["controller"] == "toy" and k["controller_label"] == "toy rule"
    assert k["solver"]["toy_steps"] == len(res.record.times) - 1
    # the rule moved the boosters, and the run got the constant-dosing yardstick
    assert np.ptp(res.record.injection[:-1, 0]) > 0.01
    assert "constant_dosing" in k
    out = tmp_path / "run"
    res.save(out, report=True)
    html = (out / "report.html").read_text()
    assert "toy" in html
    assert json.loads((out / "kpis.json").read_text())["controller"] == "toy"


def test_a_registered_type_checks_its_own_settings(toy, tmp_path):
    path = _scenario(tmp_path, "{type: toy, gian: 0.8}")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    assert "controller.gian" in exc.value.one_line()


def test_an_unknown_type_names_the_registered_choices(tmp_path):
    path = _scenario(tmp_path, "{type: rfmcp}")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    line = exc.value.one_line()
    assert "rfmcp" in line and "rfmpc" in line


def test_python_type_from_a_file_beside_the_scenario_runs_and_stays_in_bounds(tmp_path):
    (tmp_path / "rule_controller.py").write_text((OWN / "rule_controller.py").read_text())
    path = _scenario(tmp_path, '{type: python, object: "rule_controller.py:LowestNodeRule", '
                               'settings: {step: 0.05}}')
    res = dwqc_cli.run(path)
    u = res.record.injection[:-1]
    assert res.kpis["controller"] == "python"
    assert res.kpis["controller_label"] == "lowest-node rule"
    assert np.all(u >= 0.0) and np.all(u <= 1.0) and np.ptp(u[:, 0]) >= 0.05
    bad = _scenario(tmp_path, '{type: python, object: "rule_controller.py:LowestNodeRule", '
                              'settings: {step: -1}}', name="bad.yaml")
    with pytest.raises(ScenarioError) as exc:
        dwqc_cli.run(bad)
    assert "controller.settings.step" in exc.value.one_line()
    missing = _scenario(tmp_path, '{type: python, object: "nowhere.py:X"}', name="m.yaml")
    with pytest.raises(ScenarioError) as exc:
        dwqc_cli.run(missing)
    assert "nowhere.py" in exc.value.one_line()


class _Wild:
    """Answers out of bounds, then NaN, then the wrong shape: the guard keeps the plant sane."""

    needs = ()

    def __init__(self):
        self.k = 0

    def make_step(self, time_s, measurements):
        self.k += 1
        return [np.array([5.0, -1.0]), np.array([np.nan, 0.2]), np.array([0.1])][self.k % 3]


def test_your_own_object_through_run_is_guarded(tmp_path):
    path = _scenario(tmp_path, "{type: none}")
    res = dwqc_cli.run(path, controller=_Wild())
    u = res.record.injection[:-1]
    assert np.all(u >= 0.0) and np.all(u <= 1.0)
    s = res.kpis["solver"]
    assert s["external_clipped_steps"] > 0 and s["external_rejected_steps"] > 0
    assert res.kpis["controller"] == "python" and "constant_dosing" in res.kpis
    assert res.baseline is not None


def test_batch_require_gates_a_python_controller(tmp_path):
    (tmp_path / "rule_controller.py").write_text((OWN / "rule_controller.py").read_text())
    path = _scenario(tmp_path, '{type: python, object: "rule_controller.py:LowestNodeRule"}')
    out = tmp_path / "batch"
    r = CliRunner().invoke(app, ["batch", str(path), "--out", str(out), "--workers", "1",
                                 "--no-report", "-q", "--require",
                                 "in_band_fraction_overall>=0"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["batch", str(path), "--out", str(tmp_path / "b2"),
                                 "--workers", "1", "--no-report", "-q", "--require",
                                 "in_band_fraction_overall>=1.01"])
    assert r.exit_code == 1, r.output


def test_the_stages_add_up_to_the_run(tmp_path):
    path = _scenario(tmp_path, "{type: pi}")
    t0 = time.perf_counter()
    res = dwqc_cli.run(path)
    wall = time.perf_counter() - t0
    total = sum(res.stages_s.values())
    assert {"closed_loop_s", "reach_s", "kpis_s", "other_s"} <= set(res.stages_s)
    assert abs(total - wall) <= 0.5 + 0.05 * wall, (total, wall, res.stages_s)
