"""`dwqc scenario new`: a generated scenario validates, places boosters that control its
monitored nodes, adds chlorine to an .inp without it, and `dwqc simulate` runs it."""

from __future__ import annotations

import json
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
    assert "8 of 8 controlled" in out.read_text()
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
