"""Chlorine set-up for networks without one, and plant-side uncertainty."""

from __future__ import annotations

import re

import numpy as np

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import ConstantSettings
from dwqc_cli.control import build_controller
from dwqc_cli.plant import read_network
from dwqc_cli.simulate import run_closed_loop

from conftest import INP, SCENARIOS


def _no_chlorine_inp(tmp_path):
    text = INP.read_text()
    text = text.replace("Quality Chlorine mg/L", "Quality None")
    text = re.sub(r"\[SOURCES\].*?\[REACTIONS\]", "[SOURCES]\n[REACTIONS]", text, flags=re.S)
    p = tmp_path / "nochlorine.inp"
    p.write_text(text)
    return p


def _loop(path):
    sc = load_scenario(path).scenario.model_copy(update={"controller": ConstantSettings()})
    net = read_network(sc.network)
    return run_closed_loop(sc, net, build_controller(sc, net))


def test_quality_section_sets_up_chlorine(tmp_path, write_scenario):
    inp = _no_chlorine_inp(tmp_path)
    assert not read_network(inp).has_chlorine
    body = """
        network: {INP}
        time: {duration: 12h}
        boosters: [{node: 5, initial: 0.4}]
        monitored: [13, 4]
        controller: {type: constant}
        """
    p = write_scenario(body, inp=inp)
    problems = api.validate(p)
    assert len(problems) == 1 and "has no chlorine set up" in problems[0] and "quality" in problems[0]
    p = write_scenario(body + """
        quality:
          bulk_coeff: -0.5
          wall_coeff: 0.0
          initial: {100: 0.3, 200: 0.3, 300: 0.3}
          sources: [{node: 100, type: CONCEN, value: 0.3}, {node: 200, type: CONCEN, value: 0.3},
                    {node: 300, type: CONCEN, value: 0.3}]
        """, name="q.yaml", inp=inp)
    assert api.validate(p) == []
    rec = _loop(p)
    net = rec.network
    k13 = rec.quality_nodes.index("13")
    # node 13 is fed from booster 5 (0.4 mg/L) through pipe 14 with decay: below 0.4, well above 0
    late = rec.times > 6 * 3600
    assert 0.2 < rec.node_quality[late, k13].mean() < 0.4
    assert rec.injected_kg[0] > 0 and net.n_nodes == 32


def _with_uncertainty(write_scenario, name, **u):
    return write_scenario(f"""
        extends: {SCENARIOS / 'normal.yaml'}
        time: {{duration: 8h}}
        uncertainty: {u}
        """.replace("'", ""), name=name)


def test_uncertainty_is_seeded_and_changes_the_plant(write_scenario):
    base = _loop(_with_uncertainty(write_scenario, "a.yaml", demand=0.0))
    a = _loop(_with_uncertainty(write_scenario, "b.yaml", demand=0.1, bulk=0.2, wall=0.2, seed=1))
    a2 = _loop(_with_uncertainty(write_scenario, "c.yaml", demand=0.1, bulk=0.2, wall=0.2, seed=1))
    b = _loop(_with_uncertainty(write_scenario, "d.yaml", demand=0.1, bulk=0.2, wall=0.2, seed=2))
    assert np.array_equal(a.chlorine, a2.chlorine) and np.array_equal(a.flow, a2.flow)
    assert not np.allclose(a.flow, base.flow)
    assert not np.allclose(a.chlorine, b.chlorine)
    # demand noise is bounded: total pumped flow stays within +-10 % of the nominal
    pumps = [base.network.link_index(p) for p in ("101", "201", "301")]
    ratio = a.flow[:, pumps].sum(axis=1) / base.flow[:, pumps].sum(axis=1)
    assert np.all((ratio > 0.85) & (ratio < 1.15))
