"""The tidy time series and the uncontrolled baseline table of a run directory."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dwqc_cli import api
from dwqc_cli.plant import plain_epanet_quality, read_network
from dwqc_cli.results import compute_kpis
from dwqc_cli.results.tables import read_parquet_metadata
from dwqc_cli.simulate.baseline import run_uncontrolled

from conftest import INP, SCENARIOS


def _short(write_scenario):
    return write_scenario(f"""
        extends: {SCENARIOS / 'normal_base.yaml'}
        time: {{duration: 3h}}
        evaluation: {{start: 1h, end: 3h}}
        """)


def test_tidy_rows_say_node_or_link_and_role_and_units_live_in_the_metadata(tmp_path,
                                                                           write_scenario):
    res = api.simulate(_short(write_scenario), tmp_path / "run", report=False)
    sc, net = res.record.scenario, res.record.network
    path = res.run_dir / "timeseries.parquet"
    df = pd.read_parquet(path)
    assert list(df.columns) == ["time_s", "element", "element_type", "role", "variable", "value"]
    variables = set(df["variable"].astype(str))
    assert variables == {"chlorine_mg_L", "chlorine_measured_mg_L", "injection_mg_L", "flow",
                         "pressure"}          # no band rows, no unit in the flow's name
    flow = df[df["variable"] == "flow"]
    assert set(flow["element_type"].astype(str)) == {"link"}
    assert set(flow["element"].astype(str)) == set(net.link_ids)
    nodes = df[df["element_type"] == "node"]
    role = nodes.groupby("element", observed=True)["role"].first().astype(str)
    assert {n: role[n] for n in sc.monitored_ids} == {n: "monitored" for n in sc.monitored_ids}
    assert {b: role[b] for b in sc.booster_ids} == {b: "booster" for b in sc.booster_ids}
    others = set(net.node_ids) - set(sc.monitored_ids) - set(sc.booster_ids)
    assert others and {role[n] for n in others} == {"other"}
    meta = read_parquet_metadata(path)
    assert meta["units"]["flow"] == net.flow_units and meta["units"]["pressure"] == net.pressure_units
    assert meta["band_mg_L"] == {n: [0.25, 0.35] for n in sc.monitored_ids}
    assert meta["band_mg_L"] == res.kpis["band_mg_L"]
    # the flow rows are the plant's recorded flows, in order
    one = flow[flow["element"] == net.link_ids[3]]["value"].to_numpy()
    assert np.allclose(one, res.record.flow[:, 3])


def test_baseline_parquet_is_the_uncontrolled_plant(tmp_path, write_scenario):
    path = _short(write_scenario)
    res = api.simulate(path, tmp_path / "run", report=False)
    base = pd.read_parquet(res.run_dir / "baseline.parquet")
    sc = res.record.scenario
    assert list(base.columns) == ["time_s", *sc.monitored_ids]
    assert np.array_equal(base["time_s"].to_numpy(), res.record.times)
    # with no controller the boosters are the .inp's own sources: plain EPANET's values
    t, y = plain_epanet_quality(INP, sc.monitored_ids)
    idx = np.searchsorted(t, base["time_s"].to_numpy())
    assert np.abs(y[idx] - base[sc.monitored_ids].to_numpy()).max() < 1e-6
    meta = read_parquet_metadata(res.run_dir / "baseline.parquet")
    rec = run_uncontrolled(sc, read_network(sc.network))
    assert meta["in_band_fraction_overall"] == compute_kpis(rec)["in_band_fraction_overall"]
    # constant boosters at 0.3 mg/L differ from the .inp's sources: the baseline is its own run
    assert not np.allclose(base[sc.monitored_ids].to_numpy(), res.record.chlorine)


def test_an_uncontrolled_run_writes_no_baseline_of_itself(tmp_path, write_scenario):
    path = write_scenario(f"""
        extends: {SCENARIOS / 'normal_none.yaml'}
        time: {{duration: 2h}}
        evaluation: {{start: 1h, end: 2h}}
        """)
    res = api.simulate(path, tmp_path / "run", report=False)
    assert res.kpis["controller"] == "none"
    assert not (res.run_dir / "baseline.parquet").exists()


def test_the_tidy_frame_is_every_recorded_value_once_with_sorted_categories(tmp_path,
                                                                            write_scenario):
    """timeseries.parquet is the record row by row: built from integer codes (millions of rows
    for a 1 s step over a day), it equals the plain construction from object arrays."""
    from dwqc_cli.results.tables import node_roles
    res = api.simulate(_short(write_scenario), tmp_path / "run", report=False)
    rec, sc, net = res.record, res.record.scenario, res.record.network
    roles = node_roles(sc)
    parts = [(rec.node_quality, rec.quality_nodes, "chlorine_mg_L", "node"),
             (rec.chlorine_measured, sc.monitored_ids, "chlorine_measured_mg_L", "node"),
             (rec.injection, sc.booster_ids, "injection_mg_L", "node"),
             (rec.flow, net.link_ids, "flow", "link"),
             (rec.pressure, net.node_ids, "pressure", "node")]
    rows = [(t, e, kind, roles.get(e, "other") if kind == "node" else "other", var, v[k, j])
            for v, ids, var, kind in parts for k, t in enumerate(rec.times)
            for j, e in enumerate(ids)]
    plain = pd.DataFrame(rows, columns=["time_s", "element", "element_type", "role", "variable",
                                        "value"])
    for col in ("element", "variable"):
        plain[col] = plain[col].astype("category")
    plain["element_type"] = pd.Categorical(plain["element_type"], categories=["node", "link"])
    plain["role"] = pd.Categorical(plain["role"], categories=["monitored", "booster", "other"])
    got = pd.read_parquet(res.run_dir / "timeseries.parquet")
    pd.testing.assert_frame_equal(got, plain, check_categorical=True)
