"""Estimation experiments at a finer EPANET quality tolerance (``experiment_tolerance_mg_L``):
the estimation runs use it, the validation run and a twin of output experiment 0 keep the
plant's (the benchmark .inp's 0.01 mg/L), and the twin's difference from experiment 0 (the
plant's segment merging, measured in EPANET) widens the output-error bound so the bounds still
cover the plant; off by default."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.identify.pipeline import Settings, identify_state, prepare_state
from dwqc_cli.plant import quality_tolerance, read_network

ROOT = Path(__file__).resolve().parent.parent
SETTINGS = Settings(n_experiments=12, n_inflow_experiments=2, seed=3, horizon_s=3600.0)


@pytest.fixture(scope="module")
def short():
    ld = load_scenario(ROOT / "scenarios" / "normal.yaml")
    sc = ld.scenario.model_copy(update={"time": ld.scenario.time.model_copy(
        update={"duration": 8 * 3600.0})})
    return sc, read_network(sc.network)


def _tol(s):
    return s.quality.tolerance if s.quality is not None else None


def test_off_by_default_every_run_at_the_plants_tolerance(short):
    sc, net = short
    assert Settings().experiment_tolerance_mg_L is None
    prep = prepare_state(sc, net, "normal", [], SETTINGS)
    assert prep.twin is None
    assert all(_tol(s) is None for s in prep.scenarios)


def test_estimation_runs_finer_validation_and_twin_at_the_plants(short):
    sc, net = short
    assert quality_tolerance(sc.quality, net) == pytest.approx(0.01)     # the .inp's
    st = dataclasses.replace(SETTINGS, experiment_tolerance_mg_L=1e-3)
    prep = prepare_state(sc, net, "normal", [], st)
    n_est = prep.n_out + prep.n_in + prep.n_reg
    assert [_tol(s) for s in prep.scenarios[:n_est]] == [1e-3] * n_est
    val = prep.scenarios[n_est]
    assert _tol(val) is None
    assert prep.twin == len(prep.inputs) - 1 and _tol(prep.scenarios[prep.twin]) is None
    assert np.array_equal(prep.inputs[prep.twin], prep.inputs[0])
    # no finer tolerance than the plant's: nothing changes
    coarse = dataclasses.replace(SETTINGS, experiment_tolerance_mg_L=0.05)
    assert prepare_state(sc, net, "normal", [], coarse).twin is None


def test_the_plants_merging_is_measured_and_the_bounds_cover_the_plant(short):
    sc, net = short
    st = dataclasses.replace(SETTINGS, experiment_tolerance_mg_L=1e-3)
    r = identify_state(sc, net, "normal", [], st)
    merge = r.fit["calibration"]["segment_merging_mg_L"]
    assert set(merge) == set(sc.monitored_ids)
    # EPANET at 0.01 mg/L differs from itself at 0.001 on the same input, by less than the
    # tolerance's order at every node
    assert all(0.0 < v < 0.05 for v in merge.values()), merge
    assert r.fit["validation_inside_bounds_fraction"] >= 0.99
    # the bound includes the merging allowance at every step
    assert (r.model.output_error[1:] >= np.array([merge[n] for n in r.model.nodes]) - 1e-12).all()


def test_benchmark_identification_meets_the_thesis_validation_bars():
    """``dwqc identify`` of the pipe-17 scenario (its own settings: the benchmark's estimation
    experiments at 0.001 mg/L, the validation run on the plant at the .inp's 0.01): every state
    validates at RMSE <= 0.005 and max error <= 0.015 mg/L at every monitored node, inside its
    bounds."""
    from dwqc_cli.identify.artifacts import identify_all
    from dwqc_cli.pipeline import identification_settings
    ld = load_scenario(ROOT / "scenarios" / "pipe17_break.yaml")
    settings = identification_settings(ld.scenario)
    assert settings.experiment_tolerance_mg_L == pytest.approx(1e-3)
    results, _ = identify_all(ld, read_network(ld.scenario.network), settings)
    assert {r.model.state for r in results} == {"normal", "pipe17"}
    for r in results:
        assert r.fit["plant_quality_tolerance_mg_L"] == pytest.approx(0.01)
        for n, d in r.fit["nodes"].items():
            assert d["validation_rmse_mg_L"] <= 0.005, (r.model.state, n, d)
            assert d["validation_max_abs_mg_L"] <= 0.015, (r.model.state, n, d)
        assert r.fit["validation_inside_bounds_fraction"] >= 0.99
