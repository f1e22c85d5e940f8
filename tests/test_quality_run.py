"""Identification experiments on one shared hydraulic solution: EPANET's quality solver alone
on the first run's saved hydraulics gives the chlorine of full runs (to EPANET's
single-precision hydraulics file), with a pipe break held on too, and is used only where the
experiments really share their hydraulics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.identify.experiments import ExperimentBatch, _run_one, experiment_pool
from dwqc_cli.identify.pipeline import Settings, prepare_state, state_faults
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
