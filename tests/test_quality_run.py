"""Identification experiments on one shared hydraulic solution: EPANET's quality solver alone
on the first run's saved hydraulics gives the chlorine of full runs (to EPANET's
single-precision hydraulics file), with a pipe break held on too, and is used only where the
experiments really share their hydraulics; the hydraulics can be started before the
experiments' inputs are known."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.identify.experiments import (ExperimentBatch, SharedHydraulics, _run_one,
                                          experiment_pool)
from dwqc_cli.identify.pipeline import (Settings, hydraulics_scenario, prepare_state,
                                        state_faults)
from dwqc_cli.plant import read_network
from dwqc_cli.plant.quality_run import shares_hydraulics

SC = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.mark.parametrize("scenario, state", [("pipe17_break.yaml", 1), ("net3.yaml", 0)])
def test_quality_only_runs_match_full_runs(scenario, state, tmp_path, monkeypatch):
    sc = load_scenario(SC / scenario).scenario
    net = read_network(sc.network)
    name, faults = state_faults(sc)[state]
    prep = prepare_state(sc, net, name, faults, Settings(n_experiments=3, n_inflow_experiments=1))
    scs, us = prep.scenarios[:4], prep.inputs[:4]
    assert shares_hydraulics(scs)
    monkeypatch.chdir(tmp_path)
    with experiment_pool(2) as pool:
        batch = ExperimentBatch(pool, scs, net, us)
        assert batch._dir is not None and (batch._dir / "run.hyd").is_file()
        got = batch.results()
    assert list(tmp_path.iterdir()) == []        # EPANET's scratch file is not left here
    full = [_run_one((s, net, u)) for s, u in zip(scs, us)]
    assert np.array_equal(got[0].quality, full[0].quality)       # the first is the full run
    for g, f in zip(got[1:], full[1:]):
        assert g.warnings == f.warnings
        assert np.abs(g.quality - f.quality).max() < 1e-5
        assert np.abs(np.diff(f.quality, axis=0)).max() > 0.01    # the inputs move chlorine


def test_demand_noise_or_other_faults_run_in_full():
    loaded = load_scenario(SC / "pipe17_break.yaml")
    sc = loaded.scenario
    noisy = sc.model_copy(update={"uncertainty": sc.uncertainty.model_copy(
        update={"demand": 0.1})})
    assert not shares_hydraulics([sc, noisy])
    assert not shares_hydraulics([sc, sc.model_copy(update={"faults": []})])
    assert shares_hydraulics([sc, sc])


def test_hydraulics_started_before_the_inputs(tmp_path, monkeypatch):
    """A state's hydraulics run on the pool before its structure and inputs exist
    (:class:`SharedHydraulics`); every experiment then runs the quality solver alone on them,
    the chlorine of full runs, and the file goes with the batch."""
    sc = load_scenario(SC / "pipe17_break.yaml").scenario
    net = read_network(sc.network)
    st = Settings(n_experiments=3, n_inflow_experiments=1)
    name, faults = state_faults(sc)[1]
    hyd_sc, K = hydraulics_scenario(sc, net, faults, st)
    monkeypatch.chdir(tmp_path)
    with experiment_pool(2) as pool:
        h = SharedHydraulics(pool, hyd_sc, net, K, len(sc.boosters))
        prep = prepare_state(sc, net, name, faults, st)
        assert prep.K == K
        scs, us = prep.scenarios[:3], prep.inputs[:3]
        batch = ExperimentBatch(pool, scs, net, us, hydraulics=h)
        assert batch._dir == h.dir
        got = batch.results()
        assert not h.dir.exists()
        # hydraulics that are not the experiments' are not used (and are removed)
        other = SharedHydraulics(pool, hyd_sc.model_copy(update={"faults": []}), net, K,
                                 len(sc.boosters))
        batch = ExperimentBatch(pool, scs, net, us, hydraulics=other)
        assert batch._dir != other.dir and not other.dir.exists()
        batch.results()
    full = [_run_one((s, net, u)) for s, u in zip(scs, us)]
    for g, f in zip(got, full):
        assert g.warnings == f.warnings
        assert np.abs(g.quality - f.quality).max() < 1e-5
