"""Every file or directory dwqc writes is new, empty, or dwqc's own: `export --inp`,
`advise --out`, `partition --out` and `scenario new --out` refuse a user's file or folder with
one line and exit 2, before any work, and leave it untouched; they replace what they wrote."""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dwqc_cli import api
from dwqc_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _one_line_refusal(r, *words):
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1, r.output
    for w in words:
        assert w in r.output, r.output


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("targets")
    f = d / "short.yaml"
    f.write_text(textwrap.dedent(f"""
        extends: {ROOT / 'scenarios' / 'normal.yaml'}
        time: {{duration: 1h, control_step: 5 min}}
        evaluation: {{start: 0h, end: 1h}}
        controller: {{prediction_horizon: 1h, control_horizon: 1h, move_blocking: 6}}
        identification: {{n_experiments: 4}}
        """))
    res = api.simulate(f, d / "run", report=False)
    return f, res.run_dir


def test_export_never_replaces_a_users_file(short_run, tmp_path):
    _, run_dir = short_run
    mine = tmp_path / "mine.inp"
    shutil.copy(ROOT / "inp" / "thesis_benchmark.inp", mine)
    before = mine.read_bytes()
    r = runner.invoke(app, ["export", str(run_dir), "--inp", str(mine)])
    _one_line_refusal(r, "mine.inp", "exported .inp")
    assert mine.read_bytes() == before
    (tmp_path / "dir.inp").mkdir()
    _one_line_refusal(runner.invoke(app, ["export", str(run_dir), "--inp",
                                          str(tmp_path / "dir.inp")]), "directory")
    # a new file, then the same file again: dwqc's own export is replaced
    out = tmp_path / "schedule.inp"
    for _ in range(2):
        r = runner.invoke(app, ["export", str(run_dir), "--inp", str(out)])
        assert r.exit_code == 0, r.output
    assert out.read_text().startswith("; dwqc export of run")


def test_advise_out_never_replaces_a_users_file(short_run, tmp_path):
    f, _ = short_run
    mine = tmp_path / "plant_tags.csv"
    mine.write_text("tag,value\nCL2_1,0.3\n")
    args = ["advise", "--scenario", str(f), "--state", str(tmp_path / "state"), "--at", "0"]
    _one_line_refusal(runner.invoke(app, args + ["--out", str(mine)]), "plant_tags.csv",
                      "set-points")
    assert mine.read_text() == "tag,value\nCL2_1,0.3\n"
    assert not (tmp_path / "state").exists()            # refused before any work
    out = tmp_path / "setpoints.csv"
    for at in ("0", "300"):
        r = runner.invoke(app, args[:-1] + [at, "--out", str(out)])
        assert r.exit_code == 0, r.output
    assert out.read_text().startswith("time,element,quantity,value,unit,source")


def test_partition_out_only_into_new_empty_or_its_own_directory(tmp_path, monkeypatch):
    sc = ROOT / "scenarios" / "normal.yaml"
    mine = tmp_path / "figures"
    mine.mkdir()
    (mine / "partition.json").write_text('{"mine": true}')
    _one_line_refusal(runner.invoke(app, ["partition", "--scenario", str(sc), "--out",
                                          str(mine)]), "figures", "not a dwqc partition")
    assert (mine / "partition.json").read_text() == '{"mine": true}'
    monkeypatch.chdir(tmp_path)
    _one_line_refusal(runner.invoke(app, ["partition", "--scenario", str(sc), "--out", "."]),
                      "current directory")
    out = tmp_path / "maps"
    for _ in range(2):                    # new, then its own directory again
        r = runner.invoke(app, ["partition", "--scenario", str(sc), "--out", str(out)])
        assert r.exit_code == 0, r.output
    assert (out / "partition.json").is_file() and (out / ".dwqc-partition").is_file()


def test_scenario_new_out_never_a_directory_or_the_network(tmp_path):
    inp = tmp_path / "net.inp"
    shutil.copy(ROOT / "inp" / "Net3.inp", inp)
    before = inp.read_bytes()
    (tmp_path / "somedir").mkdir()
    base = ["scenario", "new", "--inp", str(inp), "-k", "2", "-m", "4", "--force"]
    _one_line_refusal(runner.invoke(app, base + ["--out", str(tmp_path / "somedir")]),
                      "somedir", "directory")
    _one_line_refusal(runner.invoke(app, base + ["--out", str(inp)]), "net.inp", "network")
    assert inp.read_bytes() == before


def test_a_network_given_as_the_scenario_points_to_scenario_new(tmp_path):
    """`simulate --scenario net.inp` (a new user's first guess): one line saying it is a
    network and the command that makes a scenario of it, not a YAML syntax error."""
    r = runner.invoke(app, ["simulate", "--scenario", str(ROOT / "inp" / "Net3.inp")])
    _one_line_refusal(r, "Net3.inp", "is an EPANET network", "dwqc scenario new --inp")
    assert "syntax" not in r.output
