"""The report's budget on the main job's plant: built in 2 s or less, one file of 8 MB or less.

The run is scenarios/pipe17_break.yaml as it stands (the benchmark network, 13 monitored nodes,
8 boosters, 48 h at 5 min, the pipe 17 break) under a rule-based ``type: python`` controller
(tests/own/rule_controller.py) instead of the RFMPC, so the test needs no identification; with
two zones' operational states and a cooperation record added the report has every figure the
RFMPC's report has, over the same number of samples.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.results import report_plotly
from dwqc_cli.results.report import plot_names, write_report
from dwqc_cli.results.report_data import load_run

from test_report import ROOT, add_states, figures

OWN = Path(__file__).resolve().parent / "own"
BUILD_S = 2.0
SIZE_B = 8 * 1024 * 1024


def _main_job(tmp: Path) -> Path:
    """scenarios/pipe17_break.yaml, its controller replaced by the rule, as one file."""
    shutil.copy(OWN / "rule_controller.py", tmp / "rule_controller.py")
    data = load_scenario(ROOT / "scenarios" / "pipe17_break.yaml").scenario.model_dump(
        mode="json", exclude={"extends"})
    data.update(name="pipe17_break", controller={
        "type": "python", "object": "rule_controller.py:LowestNodeRule"})
    p = tmp / "pipe17_break.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def test_main_job_report_builds_in_2_s_and_stays_under_8_mb(tmp_path):
    res = api.simulate(_main_job(tmp_path), tmp_path / "runs" / "pipe17_break", report=False)
    d = res.run_dir
    assert res.kpis["constant_dosing"]["chlorine_injected_kg"] > 0
    add_states(d)
    t = np.arange(0, 48 * 3600 + 1, 300.0)
    cc = 1.0 + 0.1 * np.sin(t / 3600)
    pd.DataFrame({"time_s": t, "iterations": 1 + np.arange(t.size) % 5, "cost": cc * 1.002,
                  "cost_centralized": cc}).to_parquet(d / "cooperation.parquet")
    report_plotly.plotly_js.cache_clear()          # the build reads plotly.js as a first one does
    report_plotly._js_hash.cache_clear()
    t0 = time.perf_counter()
    out = write_report([d], tmp_path / "report.html")
    build_s = time.perf_counter() - t0
    size = out.stat().st_size
    html = out.read_text()
    names = list(figures(html))
    assert names == plot_names([load_run(d)])
    assert {"run0-chlorine", "run0-fault0", "run0-map", "run0-boosters", "run0-states",
            "run0-cooperation"} <= set(names)
    # the whole run is drawn: every 5 min step of the 48 h at each monitored node
    chl = figures(html)["run0-chlorine"]
    assert len(chl["data"][0]["x"]) == 48 * 12 + 1
    assert build_s <= BUILD_S, f"report built in {build_s:.2f} s"
    assert size <= SIZE_B, f"report is {size / 1e6:.1f} MB"
