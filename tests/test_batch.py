"""Batch planning (grid, Monte-Carlo, hashes) and a real 2 x 2 batch on a 2-process LocalCluster."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from dwqc_cli import api
from dwqc_cli.batch import MC_DEFAULTS, BatchError, expand, mc_seed, parse_grid
from dwqc_cli.errors import ScenarioError

ROOT = Path(__file__).resolve().parent.parent
NORMAL = str(ROOT / "scenarios" / "normal.yaml")
PIPE17 = str(ROOT / "scenarios" / "pipe17_break.yaml")
# 12 h runs with constant boosters keep the suite fast (and independent of the library
# scenarios' controller settings); the grid value replaces the whole controller section
SHORT = ["time.duration=12h", "evaluation.end=12h", "controller={type: constant}"]
# a controller of the user's that fails while the run runs (after every check passed)
BOOM = """
import numpy as np


class Boom:
    def __init__(self, scenario, network, inputs, fail=False):
        self.fail, self.n = fail, len(scenario.boosters)

    def make_step(self, time_s, measurements):
        if self.fail and time_s > 3600:
            raise RuntimeError("boom at run time")
        return np.full(self.n, 0.3)
"""


def test_parse_grid_reads_yaml_values():
    axes = parse_grid(["controller.safety_zone=0.02,0.03", "time.duration=6h,12h",
                       "outputs.csv=true", "boosters.0.u_max=1"])
    assert [a.key for a in axes] == ["controller.safety_zone", "time.duration", "outputs.csv",
                                     "boosters.0.u_max"]
    assert axes[0].values == (0.02, 0.03)
    assert axes[1].values == ("6h", "12h")
    assert axes[2].values == (True,)
    assert axes[3].values == (1,)


@pytest.mark.parametrize("bad, words", [
    ("controller.safety_zone", "expected key=v1,v2"),
    ("=1,2", "expected key=v1,v2"),
    ("a..b=1", "not a dotted scenario path"),
    ("time.duration=6h,", "empty value"),
])
def test_parse_grid_errors_are_one_line(bad, words):
    with pytest.raises(BatchError) as exc:
        parse_grid([bad])
    assert words in str(exc.value) and "fix:" in str(exc.value) and "\n" not in str(exc.value)


def test_expand_grid_times_monte_carlo():
    specs = expand([NORMAL, PIPE17], parse_grid(SHORT + ["band.low=0.2,0.22"]),
                   monte_carlo=3, seed=7)
    assert len(specs) == 2 * 2 * 3
    assert len({s.run_id for s in specs}) == len(specs)
    assert len({s.input_hash for s in specs}) == len(specs)
    # common random numbers: sample i has the same seed in every scenario and grid point
    seeds = {(s.mc_index, s.seed) for s in specs}
    assert seeds == {(i, mc_seed(7, i)) for i in range(3)}
    assert len({mc_seed(7, i) for i in range(3)}) == 3
    s = specs[0].loaded().scenario
    assert s.time.duration == 12 * 3600 and s.band.low == 0.2
    # normal.yaml has no uncertainty section: the documented defaults apply
    assert (s.uncertainty.demand, s.uncertainty.bulk, s.uncertainty.wall) == \
        (MC_DEFAULTS["demand"], MC_DEFAULTS["bulk"], MC_DEFAULTS["wall"])
    assert s.uncertainty.seed == specs[0].seed
    # without Monte-Carlo the scenario's uncertainty is untouched
    plain = expand([NORMAL], parse_grid(SHORT))
    assert len(plain) == 1 and plain[0].seed is None
    assert not plain[0].loaded().scenario.uncertainty.active


def test_input_hash_is_content_based():
    a = expand([NORMAL], parse_grid(SHORT), monte_carlo=2, seed=1)
    b = expand([NORMAL], parse_grid(SHORT), monte_carlo=2, seed=1)
    c = expand([NORMAL], parse_grid(SHORT), monte_carlo=2, seed=2)
    assert [s.input_hash for s in a] == [s.input_hash for s in b]
    assert {s.input_hash for s in a}.isdisjoint(s.input_hash for s in c)
    # the same run twice on the command line is one run
    assert len(expand([NORMAL, NORMAL], parse_grid(SHORT))) == 1


def test_bad_grid_key_fails_before_running(tmp_path):
    with pytest.raises(ScenarioError) as exc:
        api.batch([NORMAL], tmp_path, grid=["controller.safty_zone=0.02"])
    msg = str(exc.value)
    assert "normal.yaml" in msg and "safty_zone" in msg and "unknown key" in msg
    with pytest.raises(BatchError, match="no index 99"):
        expand([NORMAL], parse_grid(["boosters.99.u_max=1"]))
    assert not (tmp_path / "summary.parquet").exists()


def test_batch_2_scenarios_x_2_samples_on_2_workers(tmp_path):
    """The issue's batch, shortened to 12 h: 4 rows, KPIs equal to each run's kpis.json, one
    failed run recorded without stopping the batch."""
    out = tmp_path / "batch"
    seen = []
    res = api.batch([NORMAL, PIPE17], out, grid=SHORT, monte_carlo=2, seed=0, workers=2,
                    report=False, progress=lambda d, t, r: seen.append((d, t, r)))
    assert (res.total, res.ran, res.skipped, res.failed) == (4, 4, 0, 0)
    df = pd.read_parquet(out / "summary.parquet")
    assert len(df) == 4 and list(df["status"]) == ["ok"] * 4
    assert list(df["scenario"]) == ["normal", "normal", "pipe17_break", "pipe17_break"]
    assert list(df["mc_index"]) == [0, 1, 0, 1]
    assert list(df["param.time.duration"]) == ["12h"] * 4
    assert all(json.loads(p)["controller"] == {"type": "constant"} for p in df["params"])
    for _, row in df.iterrows():
        kpis = json.loads((Path(row["run_dir"]) / "kpis.json").read_text())
        assert row["in_band_fraction_overall"] == pytest.approx(kpis["in_band_fraction_overall"])
        assert row["chlorine_injected_kg"] == pytest.approx(kpis["chlorine_injected_kg"])
        assert (Path(row["run_dir"]) / "manifest.json").is_file()
        assert row["wall_s"] > 0
        resolved = (Path(row["run_dir"]) / "scenario.resolved.yaml").read_text()
        assert f"seed: {row['seed']}" in resolved
    # different samples are different plant realisations
    assert df["chlorine_injected_kg"].nunique() == 4
    assert [x[0] for x in seen] == [0, 1, 2, 3, 4] and seen[0][2] is None

    # a grid value the network refuses (a monitored node it lacks) stops the batch before
    # anything runs, naming the grid point; a run that fails while it runs (a controller
    # that raises) is recorded and the others run
    with pytest.raises(ScenarioError, match="9999"):
        api.batch([NORMAL], tmp_path / "b0", grid=SHORT + ["monitored.0.node=3,9999"],
                  workers=1, report=False)
    assert not (tmp_path / "b0").exists()
    (tmp_path / "boom.py").write_text(BOOM)
    sc = tmp_path / "boom.yaml"
    sc.write_text(f"extends: {NORMAL}\ncontroller: {{type: python, object: 'boom.py:Boom'}}\n")
    res2 = api.batch([sc], tmp_path / "b2", grid=SHORT[:2] + ["controller.settings.fail=false,true"],
                     workers=1, report=False)
    assert (res2.total, res2.failed) == (2, 1)
    df2 = res2.summary.set_index("param.controller.settings.fail")
    assert df2.loc[False, "status"] == "ok"
    assert df2.loc[True, "status"] == "failed" and "boom at run time" in df2.loc[True, "error"]


def test_monte_carlo_seeds_share_one_identification_per_plant():
    """The models are identified on the nominal plant, so the seeds of a Monte-Carlo batch
    share one cache entry per plant (12 runs, 2 plants), unless identification itself runs
    under the uncertainty (``identification.uncertainty: true``)."""
    from dwqc_cli.batch.execute import plant_key, warm_up_specs

    specs = expand([PIPE17, NORMAL], [], monte_carlo=6, seed=3)
    assert len(specs) == 12 and len({s.seed for s in specs}) == 6
    keys = {plant_key(s) for s in specs}
    assert len(keys) == 2 and all(len(k) == 2 for k in keys)     # partition + identify
    warm = warm_up_specs(specs)
    assert [s.scenario_name for s in warm] == ["pipe17_break", "normal"]
    under = expand([NORMAL], parse_grid(["identification.uncertainty=true"]), monte_carlo=3)
    assert len({plant_key(s)[1] for s in under}) == 3              # one model per draw
    assert len({plant_key(s)[0] for s in under}) == 1              # the partition is nominal
    # controllers that read no model warm nothing
    assert warm_up_specs(expand([NORMAL], parse_grid(SHORT), monte_carlo=2)) == []


def test_warm_up_identifies_once_then_every_seed_reads_the_cache(tmp_path, monkeypatch):
    """After the warm-up of the one plant, no Monte-Carlo run identifies again (counted), and
    the controller's offline feasible sets are cached too (one entry for every seed)."""
    from dwqc_cli import pipeline
    from dwqc_cli.batch.execute import warm_up, warm_up_specs
    from dwqc_cli.identify import artifacts

    p = tmp_path / "short.yaml"
    p.write_text(f"extends: {ROOT / 'scenarios' / 'normal.yaml'}\n"
                 "time: {duration: 3h, control_step: 5 min}\nevaluation: {start: 1h, end: 3h}\n"
                 "controller: {type: rfmpc, prediction_horizon: 1h}\n"
                 "identification: {n_experiments: 4}\n")
    calls = []
    real = artifacts.identify_all
    monkeypatch.setattr(artifacts, "identify_all",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    specs = expand([str(p)], [], monte_carlo=4, seed=1)
    warm = warm_up_specs(specs)
    assert len(warm) == 1 and warm_up(warm[0]) is None
    assert len(calls) == 1
    feas = list((tmp_path / ".dwqc-cache" / "feasibility").iterdir())
    assert len(feas) == 1
    assert len(list((tmp_path / ".dwqc-cache" / "joint").iterdir())) == 1
    for s in specs:
        loaded = s.loaded()
        net = pipeline.network_of(loaded)
        pipeline.build_controller(loaded.scenario, net, pipeline.controller_inputs(loaded, net))
    assert len(calls) == 1
    assert list((tmp_path / ".dwqc-cache" / "feasibility").iterdir()) == feas
