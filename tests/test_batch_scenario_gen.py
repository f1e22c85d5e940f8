"""`dwqc scenario new`: a generated scenario validates, places boosters that control its
monitored nodes, adds chlorine to an .inp without it, and `dwqc simulate` runs it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import yaml
from typer.testing import CliRunner

from dwqc_cli import api
from dwqc_cli.cli import app
from dwqc_cli.scenario_gen import DEFAULT_BULK_PER_DAY, farthest_points
from dwqc_cli.plant import read_network

ROOT = Path(__file__).resolve().parent.parent


def test_scenario_new_on_net3_runs(tmp_path):
    out = tmp_path / "net3.yaml"
    r = CliRunner().invoke(app, ["scenario", "new", "--inp", str(ROOT / "inp" / "Net3.inp"),
                                 "--boosters", "4", "--monitored", "8", "--out", str(out),
                                 "--controller", "constant", "--duration-h", "12"])
    assert r.exit_code == 0, r.output
    data = yaml.safe_load(out.read_text())
    assert not Path(data["network"]).is_absolute()
    assert len(data["boosters"]) == 4 and len(data["monitored"]) == 8
    assert not set(map(str, data["monitored"])) & {b["node"] for b in data["boosters"]}
    assert data["band"] == {"low": 0.2, "high": 0.4}
    assert data["quality"]["bulk_coeff"] == DEFAULT_BULK_PER_DAY  # Net3 has no chlorine
    assert {s["node"] for s in data["quality"]["sources"]} == {"River", "Lake"}
    gen_text = out.read_text()
    m = re.search(r"Monitored: (\d+) of 8 held", gen_text)
    assert m and int(m.group(1)) >= 6, gen_text[:2000]
    assert api.validate(out) == []
    res = api.simulate(out, tmp_path / "run", report=False)
    k = res.kpis
    assert k["steps_in_window"] > 0 and k["chlorine_injected_kg"] > 0
    # chlorine reached every monitored node (boosters control them)
    assert all(v["max"] > 0.1 for v in k["chlorine_mg_L"].values())
    # an existing file is not overwritten without --force
    r2 = CliRunner().invoke(app, ["scenario", "new", "--inp", str(ROOT / "inp" / "Net3.inp"),
                                  "-k", "4", "-m", "8", "--out", str(out)])
    assert r2.exit_code == 2 and "file exists" in r2.output


def test_farthest_points_spread_and_errors(tmp_path):
    net = read_network(ROOT / "inp" / "thesis_benchmark.inp")
    junctions = [i for i, t in enumerate(net.node_types) if t == "junction"]
    pts = farthest_points(net, junctions, 5)
    assert len(set(pts)) == 5 and set(pts) <= set(junctions)
    assert farthest_points(net, junctions, 1000) == junctions
    r = CliRunner().invoke(app, ["scenario", "new", "--inp", str(ROOT / "inp" / "thesis_benchmark.inp"),
                                 "-k", "30", "-m", "30", "--out", str(tmp_path / "x.yaml")])
    assert r.exit_code == 2 and "exceed" in r.output and "fix:" in r.output


def test_scenario_new_large_network_defaults(tmp_path, monkeypatch):
    """Above LARGE_JUNCTIONS junctions the generator writes a 10 min step and caps the RFMPC
    horizon at 12 h (identification and QP cost grow with the steps); below, the horizon comes
    from the measured delays; explicit values win."""
    from dwqc_cli.scenario_gen import generator, new_scenario

    inp = ROOT / "inp" / "Net3.inp"
    small = new_scenario(inp, 3, 4, out=tmp_path / "a.yaml", baseline=False)
    assert small.scenario.time.control_step == 300.0
    c0 = small.scenario.controller
    assert 3 * 3600 <= c0.prediction_horizon <= 86400.0
    assert c0.head_blocking == 1 and c0.move_blocking > 1
    monkeypatch.setattr(generator, "LARGE_JUNCTIONS", 50)
    big = new_scenario(inp, 3, 4, out=tmp_path / "b.yaml", baseline=False)
    assert big.scenario.time.control_step == generator.LARGE_CONTROL_STEP_S
    c = big.scenario.controller
    assert c.prediction_horizon == c.control_horizon <= generator.LARGE_HORIZON_S
    assert "networks over 50 junctions" in big.yaml_text
    own = new_scenario(inp, 3, 4, out=tmp_path / "c.yaml", control_step_s=300.0,
                       horizon_s=21600.0, mode="centralized", baseline=False)
    assert own.scenario.time.control_step == 300.0
    assert own.scenario.controller.prediction_horizon == 21600.0
    assert own.scenario.controller.mode == "centralized"
