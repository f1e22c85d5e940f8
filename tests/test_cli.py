"""The command line: every bad input gives one clear line and exit 2, no traceback; runs are
never half-written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from dwqc_cli.cli import app

from conftest import INP, ROOT, SCENARIOS

runner = CliRunner()


def _cli(*args):
    return runner.invoke(app, list(map(str, args)))


def test_help_lists_every_stage():
    r = _cli("--help")
    assert r.exit_code == 0
    for cmd in ("validate", "schema", "partition", "identify", "simulate", "batch", "report",
                "advise", "export"):
        assert cmd in r.output


GOOD = f"""
network: {INP}
time: {{duration: 12h}}
boosters: [{{node: 5, initial: 0.3}}]
monitored: [13]
controller: {{type: constant}}
"""

BAD = {
    "yaml_syntax": ("network: {INP}\nboosters: [5, 8\n", "YAML syntax error", "line"),
    "unknown_key": (GOOD + "colour: blue\n", "unknown key 'colour'", "colour"),
    "unknown_node": (GOOD.replace("node: 5", "node: 555"), "booster node '555' is not a node",
                     "boosters[0].node"),
    "unknown_link": (GOOD + "faults: [{id: f, type: pipe_break, link: 999, start: '1:00'}]\n",
                     "broken pipe '999' is not a link", "faults[0]"),
    "fault_outside": (GOOD + "faults: [{id: f, type: pipe_break, link: 17, start: '13:00'}]\n",
                      "after the end of the run", "faults[0] (f).start"),
    "inverted_bounds": (GOOD.replace("{node: 5, initial: 0.3}", "{node: 5, u_min: 0.9, u_max: 0.1}"),
                        "u_min 0.9 exceeds u_max 0.1", "boosters[0]"),
    "missing_inp": (GOOD.replace(str(INP), "nowhere.inp"), "network file not found", "network"),
    "corrupt_inp": (GOOD.replace(str(INP), "corrupt.inp"), "EPANET cannot read it", "network"),
    "pump_not_pump": (GOOD + "faults: [{id: p, type: pump_failure, link: 17, start: '1:00'}]\n",
                      "pump '17' is a pipe", "faults[0]"),
}


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("command", ["validate", "simulate"])
def test_bad_input_one_line_exit_2(tmp_path, case, command):
    text, message, field = BAD[case]
    (tmp_path / "corrupt.inp").write_text("[JUNCTIONS]\n1 abc 3\n[PIPES]\n1 1 2 100 12 100\n[END]\n")
    p = tmp_path / "s.yaml"
    p.write_text(text.replace("{INP}", str(INP)))
    args = [command, p] if command == "validate" else [command, "--scenario", p, "--out",
                                                       tmp_path / "run", "-q"]
    r = _cli(*args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert lines and all(ln.startswith("error:") for ln in lines), r.output
    assert "Traceback" not in r.output
    text_out = " ".join(r.output.split())
    assert message in text_out and field in text_out and "fix:" in text_out
    assert str(p) in text_out or "corrupt.inp" in text_out or "nowhere.inp" in text_out
    assert not (tmp_path / "run").exists()


def test_debug_shows_the_traceback(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(GOOD + "colour: blue\n")
    r = subprocess.run([sys.executable, "-m", "dwqc_cli", "--debug", "validate", str(p)],
                       capture_output=True, text=True)
    assert r.returncode != 0
    r = subprocess.run([sys.executable, "-m", "dwqc_cli", "--debug", "simulate", "-s", str(p)],
                       capture_output=True, text=True)
    assert "Traceback" in r.stderr and "ScenarioError" in r.stderr


def test_simulate_writes_the_run_directory(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(GOOD)
    r = _cli("simulate", "--scenario", p, "--out", tmp_path / "run", "--csv", "--no-report")
    assert r.exit_code == 0, r.output
    assert "overall" in r.output
    files = {f.name for f in (tmp_path / "run").iterdir()}
    assert {"timeseries.parquet", "timeseries.csv", "kpis.json", "manifest.json",
            "scenario.resolved.yaml"} <= files
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["epanet_version"].startswith("2.") and str(INP) in manifest["inputs"]
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".run.partial")]


def test_killed_run_leaves_no_half_written_file(tmp_path):
    out = tmp_path / "run"
    p = tmp_path / "s.yaml"
    p.write_text(GOOD)
    assert _cli("simulate", "-s", p, "--out", out, "-q", "--no-report").exit_code == 0
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    p.write_text(GOOD.replace("12h", "48h"))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for delay in (0.8, 1.6, 2.4):
        proc = subprocess.Popen([sys.executable, "-m", "dwqc_cli", "simulate", "-s", str(p), "--out",
                                 str(out), "-q", "--csv"], env=env, cwd=ROOT)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        # the run directory holds either the old complete run or a new complete one
        files = {f.name: f.read_bytes() for f in out.iterdir()}
        if "timeseries.csv" in files:
            assert {"kpis.json", "manifest.json", "timeseries.parquet"} <= set(files)
            json.loads(files["kpis.json"])
        else:
            assert files == before
    # a later run sweeps the staging directories the killed runs left behind
    assert _cli("simulate", "-s", p, "--out", out, "-q", "--no-report").exit_code == 0
    assert not [f for f in tmp_path.iterdir() if ".partial-" in f.name]


def test_state_table_lists_the_fault_timeline_grouped_by_zone():
    from rich.console import Console

    from dwqc_cli.cli.simulate import state_table

    sw = [{"time_h": 10 + 5 / 60, "zone": z, "event": "switch", "from": "normal", "to": "disturbed",
           "switching": "soft"} for z in ("2+5+20", "8+10")]
    sw += [{"time_h": 10 + 20 / 60, "zone": z, "event": "engaged", "state": "disturbed"}
           for z in ("2+5+20", "8+10")]
    kpis = {"switching_events": sw,
            "fault_events": [{"time_h": 10.0, "fault": "pipe17", "event": "on"}],
            "operational_state_events": [{"time_h": 10 + 5 / 60, "faults": ["pipe17"]}],
            "unserved_nodes": [{"node": "15", "zone": "14", "state": "pipe25", "from_h": 10.1,
                                "duration_h": 3.9, "out_of_band_h": 2.0}]}
    c = Console(width=140, record=True)
    c.print(state_table(kpis))
    text = c.export_text()
    lines = [ln for ln in text.splitlines() if ln.startswith("│")]
    assert "10:00" in lines[0] and "fault pipe17 starts" in lines[0]
    assert any("zone 2+5+20 / 8+10: normal → disturbed, soft switch, new controller alone from 10:20"
               in ln for ln in lines)
    assert any("node 15 unserved (zone 14, state pipe25) for 3.9 h, out of band 2.0 h" in ln for ln in lines)
    assert state_table({"switching_events": [], "fault_events": []}) is None
    # a switch that never engaged (hard, no hold) does not borrow a later switch's engage time
    later = [{"time_h": 10.0, "zone": "14", "event": "switch", "from": "normal", "to": "emergency",
              "switching": "hard"},
             {"time_h": 12.0, "zone": "14", "event": "switch", "from": "emergency", "to": "normal",
              "switching": "soft"},
             {"time_h": 12.25, "zone": "14", "event": "engaged", "state": "normal"}]
    c = Console(width=140, record=True)
    c.print(state_table({"switching_events": later, "fault_events": []}))
    rows = [ln for ln in c.export_text().splitlines() if "zone 14" in ln]
    assert "alone from" not in rows[0] and rows[1].rstrip(" │").endswith("alone from 12:15")


def test_simulate_without_scenario_outside_the_repository_says_what_to_pass(tmp_path, monkeypatch):
    """The default scenario is the repository's main job; elsewhere simulate says so and names
    the option (exit 2), instead of 'file not found' for a path the user never typed."""
    monkeypatch.chdir(tmp_path)
    r = _cli("simulate")
    assert r.exit_code == 2
    out = " ".join(r.output.split())
    assert "no --scenario given" in out and "pass --scenario FILE" in out
    assert not (tmp_path / "runs").exists()


def test_simulate_tables_what_cannot_be_served_and_where_the_model_misses():
    """A generated scenario's run names many nodes: simulate prints them as two tables (one
    row per node: why, when in clock time capped at the window's end, share) instead of a
    wall of warning sentences; the sentences stay in kpis.json."""
    from rich.console import Console

    from dwqc_cli.cli.simulate import misfit_table, unserved_table
    kpis = {"evaluation_window_h": [12.0, 24.0],
            "unserved_nodes": [
                {"kind": "normal_state", "node": "J-45", "reason": "band unattainable part of the time",
                 "share_of_window": 0.159, "hours": [[22.1667, 24.0833]], "detail": "long sentence"},
                {"kind": "normal_state", "node": "J-9", "reason": "unreachable", "detail": "x"},
                {"kind": "normal_state", "node": "J-333", "reason": "r", "share_of_window": 0.795,
                 "detail": "x"},
                {"kind": "emergency", "node": "J-1", "zone": "z", "state": "emergency"}],
            "model_misfit_nodes": [
                {"state": "normal", "node": "J-116", "validation_rmse_mg_L": 0.011,
                 "validation_max_abs_mg_L": 0.062, "safety_zone_mg_L": 0.0447,
                 "output_error_bound_mg_L": 0.0447, "handling": "long sentence"}]}
    con = Console(width=140, record=True)
    con.print(unserved_table(kpis))
    con.print(misfit_table(kpis))
    text = con.export_text()
    assert "22:10–24:00" in text and "15.9 %" in text            # capped at the window's end
    assert "J-9" in text and "whole window" in text and "100.0 %" in text
    # no spans recorded and 79.5 % of the window: never called the whole window
    row = next(ln for ln in text.splitlines() if "J-333" in ln)
    assert "part of the window" in row and "whole window" not in row and "79.5 %" in row
    assert "J-1 " not in text                                   # emergency nodes: state table
    assert "0.0110 / 0.062" in text and "error bound 0.045 vs safety zone 0.045" in text
    assert unserved_table({"unserved_nodes": []}) is None and misfit_table({}) is None


def test_stages_add_up_to_the_process_wall_time(tmp_path):
    """manifest.json ``stages_s`` accounts for the whole ``dwqc simulate`` process (startup,
    every stage, the report) within 3 s + 5 %: no work is done outside a stage."""
    import json
    import time
    out = tmp_path / "run"
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "dwqc_cli", "simulate", "-s",
                        str(ROOT / "scenarios" / "net1.yaml"), "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "manifest.json").read_text())
    st = m["stages_s"]
    assert "startup_s" in st and st["startup_s"] > 0
    assert abs(wall - sum(st.values())) <= 3.0 + 0.05 * wall, (wall, st)
    assert m["wall_s"] == pytest.approx(sum(st.values()))


def test_a_misspelt_key_is_one_line_not_its_consequences(tmp_path):
    """`monitord:` for `monitored:` is one problem: the 'did you mean' line, not also the
    missing monitored nodes that follow from it."""
    p = tmp_path / "s.yaml"
    p.write_text(GOOD.replace("controller: {type: constant}", "controller: {type: rfmpc}")
                 .replace("monitored:", "monitord:"))
    r = _cli("validate", p)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1, r.output
    assert "did you mean 'monitored'" in " ".join(r.output.split())
