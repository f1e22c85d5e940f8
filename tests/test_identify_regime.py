"""Regime experiments: identification excites the boosters around the level they will run at
(their ``initial``, a generated scenario's best constant) where the ladder design misses it, and
the model is then right there, checked against EPANET on the thesis benchmark (short horizon)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.identify.diagnostics import regime_fit
from dwqc_cli.identify.experiments import Design, make_inputs, regime_design, run_experiments
from dwqc_cli.identify.pipeline import Settings, identify_state
from dwqc_cli.plant import read_network

ROOT = Path(__file__).resolve().parent.parent
HOURS = 14
SETTINGS = Settings(n_experiments=16, n_inflow_experiments=4, seed=3, horizon_s=2 * 3600.0)


def _short():
    ld = load_scenario(ROOT / "scenarios" / "normal.yaml")
    sc = ld.scenario.model_copy(update={"time": ld.scenario.time.model_copy(
        update={"duration": HOURS * 3600.0})})
    return sc, read_network(sc.network)


def _ladder(B: int, lo: float, hi: float) -> Design:
    return Design(lo=np.full(B, lo), hi=np.full(B, hi), passes=np.zeros(B, dtype=bool))


def test_regime_design_only_where_the_ladder_misses_the_operating_level():
    sc, _net = _short()           # every booster initial 0.3 mg/L, bounds [0, 1]
    B = len(sc.boosters)
    assert regime_design(sc, _ladder(B, 0.25, 0.4), None, 0.15) is None
    d = regime_design(sc, _ladder(B, 0.32, 0.47), None, 0.15, hold_steps=48)
    assert d is not None and d.hold_steps == 48 and not d.passes.any()
    assert np.allclose(d.lo, 0.225) and np.allclose(d.hi, 0.375)
    # a booster whose bounds are narrower than the amplitude keeps its band inside the bounds
    b0 = sc.boosters[0].model_copy(update={"u_max": 0.32, "initial": 0.3})
    sc2 = sc.model_copy(update={"boosters": [b0, *sc.boosters[1:]]})
    d2 = regime_design(sc2, _ladder(B, 0.32, 0.47), None, 0.15)
    assert d2.lo[0] >= 0.0 and d2.hi[0] <= 0.32 + 1e-12 and d2.lo[0] <= 0.3 <= d2.hi[0]
    u = make_inputs(d, 200, 0, 0)
    assert u.min() >= 0.225 - 1e-12 and u.max() <= 0.375 + 1e-12
    assert (np.diff(u, axis=0) != 0).any(axis=1)[np.arange(199) % 48 != 47].sum() == 0


@pytest.fixture(scope="module")
def both():
    sc, net = _short()
    plain = identify_state(sc, net, "normal", [], SETTINGS)
    reg = identify_state(sc, net, "normal", [],
                         dataclasses.replace(SETTINGS, n_regime_experiments=2))
    return sc, net, plain, reg


def test_regime_experiments_make_the_model_right_at_the_operating_level(both):
    sc, net, plain, reg = both
    assert plain.fit["n_regime_experiments"] == 0 and "regime_fit" not in plain.fit
    f = reg.fit
    assert f["n_regime_experiments"] == 2
    assert f["regime_fit"]["levels_mg_L"] == [b.initial for b in sc.boosters]
    # the plain model on the same constant EPANET run, for comparison
    K = plain.model.n_steps
    u = np.repeat(np.array(f["regime_fit"]["levels_mg_L"])[None, :], K, axis=0)
    run_sc = sc.model_copy(update={
        "time": sc.time.model_copy(update={"duration": K * float(sc.time.control_step)})})
    run = run_experiments([run_sc], net, [u], workers=1)[0]
    midx = np.array([net.node_index(m) for m in sc.monitored_ids])
    before = regime_fit(plain.model, run, midx)
    after = f["regime_fit"]
    assert after["rmse_mg_L"] < before["rmse_mg_L"]
    assert after["max_abs_mg_L"] < before["max_abs_mg_L"]
    # and the model stays as good on the ladder design's fresh validation run
    for n, d in f["nodes"].items():
        assert d["validation_rmse_mg_L"] < 0.008, (n, d)
        assert d["validation_rmse_mg_L"] <= plain.fit["nodes"][n]["validation_rmse_mg_L"] + 1e-3
