"""Identification against EPANET on a short benchmark horizon (few experiments, fast)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.identify.estimate import estimate
from dwqc_cli.identify.model import StateModel
from dwqc_cli.identify.pipeline import Settings, identify_state, simulate_with_max
from dwqc_cli.plant import read_network

ROOT = Path(__file__).resolve().parent.parent
LINEAR_NODES = ["3", "4", "6", "7", "13", "22", "23", "27"]  # not behind a pass-through booster


@pytest.fixture(scope="module")
def short():
    ld = load_scenario(ROOT / "scenarios" / "normal.yaml")
    sc = ld.scenario.model_copy(update={"time": ld.scenario.time.model_copy(
        update={"duration": 14 * 3600.0})})
    net = read_network(sc.network)
    settings = Settings(n_experiments=16, seed=3, horizon_s=2 * 3600.0,
                        pass_prob=0.0)
    return sc, net, settings, identify_state(sc, net, "normal", [], settings)


def test_estimator_recovers_a_linear_system_and_boxes_contain_it():
    rng = np.random.default_rng(0)
    E, K, B = 20, 30, 2
    X = rng.uniform(0.2, 0.6, (E, K, B))
    k = np.repeat(np.arange(3, K), 2)
    b = np.tile([0, 1], K - 3)
    d = np.tile([2, 3], K - 3)
    true = 0.5 + 0.3 * np.sin(k / 5.0) * (b == 0) + 0.1 * b
    Y = np.zeros((E, K, 1))
    np.add.at(Y, (slice(None), k, 0), (true * X[:, k - d, b]))
    Y[:, :, 0] += 0.1 + rng.normal(0, 1e-4, (E, K))
    est = estimate(k, np.zeros_like(k), b, d, true * 0, 1, X, np.ones_like(X, bool), Y,
                   np.ones_like(Y, bool))
    assert np.max(np.abs(est.nominal - true)) < 1e-2
    assert np.all(est.lo <= est.nominal + 1e-12) and np.all(est.hi >= est.nominal - 1e-12)
    assert np.all(est.free_lo[3:] <= 0.1 + 1e-2) and np.all(est.free_hi[3:] >= 0.1 - 1e-2)


def test_model_predicts_epanet_on_fresh_inputs(short):
    sc, net, settings, r = short
    f = r.fit
    for n in LINEAR_NODES:
        assert f["nodes"][n]["validation_rmse_mg_L"] < 0.012, (n, f["nodes"][n])
    assert f["validation_inside_bounds_fraction"] > 0.6
    m = r.model
    assert np.all(m.terms.lo <= m.terms.nominal + 1e-12)
    assert np.all(m.terms.hi >= m.terms.nominal - 1e-12)
    assert m.n_steps == int((14 + 2) * 3600 / 300)


def test_prediction_matches_simulation(short):
    _sc, _net, _s, r = short
    m = r.model
    u = r.validation["v"]
    y = m.simulate(u)
    G, f = m.prediction(10, 20, u[:10])
    Y = (G @ u[10:30].reshape(-1) + f).reshape(20, m.n_outputs)
    assert np.allclose(Y, y[11:31], atol=1e-9)
    sim = simulate_with_max(m, r.validation["u"])
    assert np.all(sim["y_lo"] <= sim["y"] + 1e-9) and np.all(sim["y_hi"] >= sim["y"] - 1e-9)


def test_artifacts_are_deterministic(short, tmp_path):
    sc, net, settings, r = short
    r2 = identify_state(sc, net, "normal", [], settings)
    for i, res in enumerate((r, r2)):
        res.model.save(tmp_path / f"m{i}")
    assert (tmp_path / "m0.npz").read_bytes() == (tmp_path / "m1.npz").read_bytes()
    assert (tmp_path / "m0.json").read_bytes() == (tmp_path / "m1.json").read_bytes()
    assert json.dumps(r.fit, sort_keys=True) == json.dumps(r2.fit, sort_keys=True)
    back = StateModel.load(tmp_path / "m0")
    assert np.array_equal(back.terms.nominal, r.model.terms.nominal)
