"""`dwqc identify` end to end on a short benchmark run: artifacts, cache reload, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dwqc_cli.cli import app

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("ident")
    p = d / "short.yaml"
    p.write_text(f"extends: {ROOT / 'scenarios' / 'normal.yaml'}\n"
                 "time: {duration: 3h, control_step: 5 min}\nevaluation: {start: 1h, end: 3h}\n"
                 "controller: {type: rfmpc, prediction_horizon: 1h}\n"
                 "identification: {n_experiments: 4}\n")
    return p


def _run(*args):
    return runner.invoke(app, ["identify", *args])


def test_identify_writes_models_fit_and_plots_then_reloads(short_scenario, tmp_path):
    out = tmp_path / "out"
    r = _run("--scenario", str(short_scenario), "--out", str(out), "--workers", "1")
    assert r.exit_code == 0, r.output
    fit = json.loads((out / "fit.json").read_text())
    st = fit["states"]["normal"]
    for key in ("validation_rmse_mg_L", "validation_max_abs_mg_L",
                "validation_inside_bounds_fraction"):
        assert key in st and all(key in n for n in st["nodes"].values())
    # the validation's own resolution, the benchmark .inp's quality tolerance, shown with it
    assert st["plant_quality_tolerance_mg_L"] == 0.01
    assert "quality tolerance 0.01 mg/L" in " ".join(r.output.split())
    assert (out / "models" / "normal.npz").is_file() and (out / "models" / "normal.json").is_file()
    man = json.loads((out / "manifest.json").read_text())
    assert "total_s" in man["time_per_state_s"]["normal"]
    assert list((out / "plots").glob("*.png"))
    # same inputs again: served from the cache beside the scenario
    r2 = _run("--scenario", str(short_scenario), "--workers", "1")
    assert r2.exit_code == 0, r2.output
    assert "cached" in r2.output
    from dwqc_cli import api
    from dwqc_cli.config import load_scenario
    models = api.models_for(load_scenario(short_scenario))
    assert set(models) == {"normal"}
    assert models["normal"].n_steps == int(4 * 3600 / 300)


def test_identify_then_simulate_identifies_once(short_scenario, tmp_path, monkeypatch):
    """The scenario's identification section is the settings of both commands: simulate
    reuses what identify cached (identifying again would raise here)."""
    r = _run("--scenario", str(short_scenario), "--workers", "1")
    assert r.exit_code == 0, r.output
    from dwqc_cli.identify import artifacts

    def no_second_identification(*a, **k):
        raise AssertionError("simulate identified again")
    monkeypatch.setattr(artifacts, "identify_all", no_second_identification)
    r = runner.invoke(app, ["simulate", "--scenario", str(short_scenario), "--out",
                            str(tmp_path / "run"), "--no-report", "--quiet"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "kpis.json").is_file()


@pytest.mark.parametrize("args", [["--scenario", "does/not/exist.yaml"],
                                  ["--scenario", "{bad}"]])
def test_bad_input_is_one_line_exit_2(short_scenario, args):
    bad = short_scenario.parent / "bad_structure.yaml"
    bad.write_text(f"extends: {short_scenario.name}\nidentification: {{structure: nonsense}}\n")
    args = [a.replace("{bad}", str(bad)) for a in args]
    r = _run(*args)
    assert r.exit_code == 2, r.output
    assert len([ln for ln in r.output.strip().splitlines() if ln.strip()]) == 1, r.output


def test_notebook_run_in_memory_then_save(short_scenario, tmp_path, monkeypatch):
    """dwqc_cli.run: in memory (nothing written in the working directory), WNTR-style wide
    frames, safety_zone 'auto' resolved once per node and used by the QPs and the KPIs alike;
    .save(dir) writes the CLI's run directory with the same kpis."""
    import dwqc_cli as dwqc
    work = tmp_path / "empty"
    work.mkdir()
    monkeypatch.chdir(work)
    res = dwqc.run(short_scenario, overrides={"controller.safety_zone": "auto",
                                              "controller.mode": "distributed"})
    assert list(work.iterdir()) == []
    chl = res.node["chlorine_mg_L"]
    mon = res.scenario.monitored_ids
    assert set(mon) <= set(chl.columns) and chl.index.name == "time"
    assert (chl.index[1] - chl.index[0]).total_seconds() == 300.0
    assert set(res.link["flow"].columns) == set(res.network.link_ids)
    sz = res.kpis["safety_zone_mg_L"]
    assert set(sz) == set(mon) and len({round(v, 6) for v in sz.values()}) > 1
    assert sz == res.record.safety_zone
    ctrl_sz = res.kpis["solver"]["safety_zone_mg_L"]        # what the controller's QPs used
    assert ctrl_sz == sz
    y = chl[mon].to_numpy()
    lo, hi = 0.25, 0.35
    start, end = (h * 3600 for h in res.kpis["evaluation_window_h"])
    t_s = chl.index.total_seconds()
    win = (t_s >= start - 1e-9) & (t_s <= end + 1e-9)
    eps = np.array([sz[n] for n in mon])
    tight = ((y[win] >= lo + eps) & (y[win] <= hi - eps)).mean()
    assert res.kpis["tightened_band_fraction_overall"] == pytest.approx(tight)
    # the identification's misfits (fit.json) reach kpis.json and the warnings
    from dwqc_cli import pipeline
    fit = pipeline.identification_fit(res.loaded, res.network)
    assert fit and {(m["state"], m["node"]) for m in res.kpis["model_misfit_nodes"]} == {
        (s, n) for s, f in fit["states"].items() for n in f.get("missed_nodes", {})}
    assert sum("model: state" in w for w in res.warnings) == len(res.kpis["model_misfit_nodes"])
    out = res.save(tmp_path / "run")
    assert json.loads((out / "kpis.json").read_text()) == json.loads(json.dumps(res.kpis))
    assert list(work.iterdir()) == []
