"""Identification against EPANET on a short benchmark horizon (few experiments, fast)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.identify.estimate import estimate
from dwqc_cli.identify.model import StateModel, Terms
from dwqc_cli.identify.pipeline import (Settings, identify_state, pair_coefficients,
                                        simulate_with_max, state_faults)
from dwqc_cli.plant import read_network

ROOT = Path(__file__).resolve().parent.parent
HOURS = 14


def _short(name: str):
    ld = load_scenario(ROOT / "scenarios" / name)
    sc = ld.scenario.model_copy(update={"time": ld.scenario.time.model_copy(
        update={"duration": HOURS * 3600.0})})
    return sc, read_network(sc.network)


SETTINGS = Settings(n_experiments=16, n_inflow_experiments=4, seed=3, horizon_s=2 * 3600.0)


@pytest.fixture(scope="module")
def short():
    sc, net = _short("normal.yaml")
    return sc, net, SETTINGS, identify_state(sc, net, "normal", [], SETTINGS)


@pytest.fixture(scope="module")
def short_fault():
    sc, net = _short("pipe17_break.yaml")
    name, faults = state_faults(sc)[1]
    return identify_state(sc, net, name, faults, SETTINGS)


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
    for box in ("scaled", "lp"):
        est = estimate(k, np.zeros_like(k), b, d, true * 0, 1, X, np.ones_like(X, bool), Y,
                       np.ones_like(Y, bool), box=box)
        assert np.max(np.abs(est.nominal - true)) < 1e-2
        assert np.all(est.lo <= est.nominal + 1e-12) and np.all(est.hi >= est.nominal - 1e-12)
        # every estimation experiment is explained by some parameter vector in the box
        phi_lo = np.zeros((E, K)); phi_hi = np.zeros((E, K))
        np.add.at(phi_lo, (slice(None), k), est.lo * X[:, k - d, b])
        np.add.at(phi_hi, (slice(None), k), est.hi * X[:, k - d, b])
        y = Y[:, 3:, 0]
        assert np.all(y >= phi_lo[:, 3:] + est.free_lo[3:, 0] - 1e-9)
        assert np.all(y <= phi_hi[:, 3:] + est.free_hi[3:, 0] + 1e-9)


def test_prediction_interval_handles_inputs_of_either_sign():
    rng = np.random.default_rng(1)
    K, B, N, T = 12, 2, 2, 40
    k = rng.integers(1, K, T); d = rng.integers(1, 4, T)
    nom = rng.normal(0.5, 0.3, T); rad = rng.uniform(0, 0.2, T)
    free = rng.uniform(0, 0.2, (K, N))
    m = StateModel(state="s", boosters=("a", "b"), booster_types=("SETPOINT", "SETPOINT"),
                   nodes=("x", "y"), control_step_s=300.0, n_steps=K,
                   terms=Terms(k, rng.integers(0, N, T), rng.integers(0, B, T), d, nom,
                               nom - rad, nom + rad).sorted_by_k(),
                   free=free, free_lo=free - 0.01, free_hi=free + 0.01)
    k0, H = 3, 6
    u_past = rng.normal(0, 1, (k0, B))
    U = rng.normal(0, 1, H * B)
    lo, hi = m.prediction_interval(k0, H, u_past, U)
    # brute force: extreme points of each term's box per sign of its input
    samples = []
    for _ in range(400):
        th = np.where(rng.random(T) < 0.5, m.terms.lo, m.terms.hi)
        mm = StateModel(**{**m.__dict__, "terms": Terms(m.terms.k, m.terms.row, m.terms.b,
                                                        m.terms.d, th, th, th)})
        G, f = mm.prediction(k0, H, u_past)
        samples.append(G @ U + f)
    s = np.array(samples)
    G, f = m.prediction(k0, H, u_past)
    y0 = G @ U + f
    assert np.all(lo <= y0 + 1e-12) and np.all(hi >= y0 - 1e-12)
    assert np.all(s.min(axis=0) >= lo - 0.01 - 1e-9) and np.all(s.max(axis=0) <= hi + 0.01 + 1e-9)


def test_model_predicts_epanet_on_fresh_inputs_inside_bounds(short):
    sc, net, settings, r = short
    f = r.fit
    for n, d in f["nodes"].items():
        assert d["validation_rmse_mg_L"] < 0.008, (n, d)
        assert d["validation_inside_bounds_fraction"] >= 0.97, (n, d)
    assert f["validation_inside_bounds_fraction"] >= 0.99
    m = r.model
    assert np.all(m.terms.lo <= m.terms.nominal + 1e-12)
    assert np.all(m.terms.hi >= m.terms.nominal - 1e-12)
    assert m.output_error is not None and np.all(m.output_error >= 0)
    assert np.all(m.free_lo <= m.free - m.output_error + 1e-12)
    assert m.n_steps == int((HOURS + 2) * 3600 / 300)


def test_impact_coefficient_5_13_in_thesis_range(short):
    m = short[3].model
    c = pair_coefficients(m, "5", "13")[120:133]          # hour [10, 11]
    # thesis Fig 6.16: about 0.925-0.965. Single steps where the kernel splits the delay set
    # over two paths scatter by a few hundredths; the hour's mean and median must sit in range
    assert 0.91 <= float(np.mean(c)) <= 0.97, c
    assert 0.915 <= float(np.median(c)) <= 0.97, c
    assert 0.8 <= float(c.min()) and float(c.max()) <= 1.0, c


def test_fault_state_changes_the_9_12_node_to_node_coefficient(short, short_fault):
    a = short[3].fit["node_to_node"]["9->12"]
    b = short_fault.fit["node_to_node"]["9->12"]
    assert a["linked"] and b["linked"]
    # normal: 12 is fed from 9 and 11; pipe 17 broken: mostly from 9 (thesis Figs 6.18, 6.20)
    assert b["nominal_mean"] - a["nominal_mean"] > 0.05, (a, b)


def test_uncertainty_widens_bounds_and_they_still_hold():
    sc, net = _short("normal_mismatch.yaml")
    s_on = Settings(**{**SETTINGS.__dict__, "uncertainty": True, "node_pairs": ()})
    s_off = Settings(**{**SETTINGS.__dict__, "uncertainty": False, "node_pairs": ()})
    on = identify_state(sc, net, "normal", [], s_on).fit
    off = identify_state(sc, net, "normal", [], s_off).fit
    assert on["mean_interval_width_mg_L"] > off["mean_interval_width_mg_L"]
    assert on["validation_inside_bounds_fraction"] >= 0.99, on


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
    # batched simulation = one experiment at a time
    both = simulate_with_max(m, np.stack([r.validation["u"]] * 2))
    assert np.allclose(both["y"][1], sim["y"]) and np.allclose(both["y_hi"][0], sim["y_hi"])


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
    assert np.array_equal(back.output_error, r.model.output_error)


def test_fit_names_the_nodes_it_misses_and_why(short):
    """fit.json's missed_nodes lists exactly the monitored nodes whose validation error (the
    fresh EPANET run) exceeds the tolerances, each with a reason and a warning line."""
    from dwqc_cli.identify.diagnostics import missed_nodes
    from dwqc_cli.identify.regime import mean_gains

    sc, net, settings, r = short
    f = r.fit
    over = {n for n, d in f["nodes"].items()
            if d["validation_rmse_mg_L"] > settings.fit_rmse_mg_L
            or d["validation_max_abs_mg_L"] > settings.fit_max_mg_L}
    assert set(f["missed_nodes"]) == over
    assert len(f["warnings"]) == len(over)
    m = r.model
    g = mean_gains(m.terms.k, m.terms.row, m.terms.b, m.terms.nominal, m.n_outputs,
                   m.n_inputs, k_from=1, k_to=m.n_steps)
    strict = missed_nodes(m, f, g, m.n_steps, rmse_tol=0.0, max_tol=0.0)
    assert set(strict) == set(m.nodes)
    for node, d in strict.items():
        assert d["reason"] and d["handling"]
        j = m.nodes.index(node)
        if g[j].max() < 0.05:
            assert "no booster reaches it" in d["reason"]
        else:
            assert "controlled" in d["reason"] or "horizon" in d["reason"]
