"""The examples run cleanly as ``python examples/X.py`` from an empty directory, write only
where they are told (or into a temporary directory), and produce what they promise."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def _run(tmp_path: Path, script: str, *args: str) -> subprocess.CompletedProcess:
    empty = tmp_path / "empty"
    empty.mkdir()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=empty, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr and "Warning" not in r.stderr, r.stderr
    assert list(empty.iterdir()) == [], "an example wrote into the working directory"
    return r


def test_every_example_is_tested_and_documented():
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert len(scripts) >= 3
    readme = (EXAMPLES / "README.md").read_text()
    here = Path(__file__).read_text()
    for s in scripts:
        assert s in readme, f"{s} missing from examples/README.md"
        assert f'"{s}"' in here, f"{s} has no test"


def test_pipe17_story_plots_nodes_9_and_12(tmp_path):
    r = _run(tmp_path, "pipe17_story.py", "--hours", "13")
    png = Path(r.stdout.strip().splitlines()[-1].removeprefix("plot in "))
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"
    assert str(png).startswith(str(tmp_path / "tmp")), "the default output is a temp dir"
    assert "in band:" in r.stdout and "normal -> disturbed" in r.stdout


def test_own_network_sets_up_net3_and_reads_the_results(tmp_path):
    """Over a day on Net3 control matters: the run beats the uncontrolled network by a wide
    margin (EPANET's numbers, read back from the run directory)."""
    out = tmp_path / "out"
    r = _run(tmp_path, "own_network.py", "--out", str(out), "--hours", "24")
    assert (out / "my_network.yaml").is_file()
    run = out / "run"
    for f in ("timeseries.parquet", "kpis.json", "baseline.parquet", "manifest.json"):
        assert (run / f).is_file(), f
    assert not (run / "report.html").exists()
    assert "controls" in r.stdout and "links' flows in GPM" in r.stdout
    assert list((tmp_path / "tmp").iterdir()) == []      # --out given: no temp dir
    k = json.loads((run / "kpis.json").read_text())
    from dwqc_cli.results.tables import read_parquet_metadata
    without = read_parquet_metadata(run / "baseline.parquet")["in_band_fraction_overall"]
    assert k["in_band_fraction_overall"] >= without + 0.1, (k["in_band_fraction_overall"], without)
    assert "control matters here" in r.stdout


def test_monte_carlo_batch_and_its_summary(tmp_path):
    out = tmp_path / "out"
    r = _run(tmp_path, "monte_carlo.py", "--out", str(out), "--samples", "2", "--hours", "3",
             "--workers", "1")
    df = pd.read_parquet(out / "batch" / "summary.parquet")
    assert len(df) == 4 and set(df["status"]) == {"ok"}
    assert df.groupby("scenario")["mc_index"].nunique().tolist() == [2, 2]
    assert (out / "monte_carlo_in_band.png").is_file()
    assert "4 runs: 4 ran" in r.stdout
    # rfmpc is in the batch, and the script says what the samples mean
    assert set(df["scenario"]) == {"normal", "normal_base"}         # rfmpc and constant
    assert "RFMPC: in band" in r.stdout and "What it means" in r.stdout


def test_my_controller_runs_through_a_scenario_file_and_dwqc_run(tmp_path):
    out = tmp_path / "out"
    r = _run(tmp_path, "my_controller.py", "--out", str(out), "--hours", "8")
    k = json.loads((out / "run" / "kpis.json").read_text())
    assert k["controller"] == "python" and k["controller_label"] == "zone rule"
    assert (out / "run" / "report.html").is_file()
    moves = k["solver"]["rule_raises"] + k["solver"]["rule_lowers"]
    assert moves > 0 and k["solver"]["external_clipped_steps"] >= 0
    # the scenario file and the object give the same run (the rule is deterministic)
    lines = [x for x in r.stdout.splitlines() if "in band" in x]
    assert len(lines) == 2 and lines[0].split("in band")[1] == lines[1].split("in band")[1]
    assert f"{100 * k['in_band_fraction_overall']:6.2f} %" in lines[0]


def test_monte_carlo_runs_when_port_8787_is_taken(tmp_path):
    """Dask's dashboard port may be held by another program (a notebook's cluster): the batch
    still runs, with no warning on stderr."""
    with socket.socket() as held:
        held.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            held.bind(("127.0.0.1", 8787))
            held.listen()
        except OSError:
            pass                                    # taken already: the case under test
        out = tmp_path / "out"
        _run(tmp_path, "monte_carlo.py", "--out", str(out), "--samples", "1", "--hours", "2",
             "--workers", "1")
    assert (out / "batch" / "summary.parquet").is_file()


def test_advise_replay_gives_the_runs_set_points_and_names_bad_data(tmp_path):
    out = tmp_path / "out"
    r = _run(tmp_path, "advise_replay.py", "--out", str(out), "--hours", "1")
    assert "largest set-point difference 0.0e+00 mg/L over 12 steps" in r.stdout
    assert "same answer True" in r.stdout
    audit = next(x for x in r.stdout.splitlines() if x.startswith("audit:"))
    for kind in ("duplicate 1", "implausible 1", "missing 1"):
        assert kind in audit, audit
    assert len(list((out / "scada").glob("*.csv"))) == 12
    assert (out / "run.inp").read_text().startswith("; dwqc export of run")
    assert (out / "state" / "state.json").is_file() and (out / "setpoints.json").is_file()


def test_example_scenario_validates_and_overrides_its_base():
    from dwqc_cli import api
    from dwqc_cli.config import load_scenario

    path = EXAMPLES / "pipe17_safety_zone.yaml"
    assert api.validate(path) == []
    sc = load_scenario(path).scenario
    assert sc.controller.safety_zone == 0.02 and sc.controller.mode == "distributed"
    assert [f.id for f in sc.faults] == ["pipe17"]


@pytest.mark.parametrize("script", ["pipe17_story.py", "own_network.py", "monte_carlo.py",
                                    "my_controller.py", "advise_replay.py"])
def test_examples_resolve_paths_from_their_own_file(script):
    text = (EXAMPLES / script).read_text()
    assert "Path(__file__).resolve()" in text
    assert "os.chdir" not in text
