"""Issue 5 acceptance on a real network: Net3 under decentralized RFMPC with the thesis settings
(Hp = Hc = 24 h at 5 min, band 0.2-0.4 mg/L), the full 24 h scenario run in closed loop against
EPANET. Every monitored node the partition says is controlled stays in band >= 99% of the
evaluation window, all of them together >= 99.5%. Models come from the identification cache
beside the scenario (``scenarios/.dwqc-cache/``) or are identified on the first run (~10 s)."""

import json
from pathlib import Path

import pandas as pd
import pytest

from dwqc_cli import api
from dwqc_cli.config.loader import load_scenario
from dwqc_cli.partition import partition

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "net3_rfmpc.yaml"


@pytest.mark.slow
def test_net3_rfmpc_holds_every_controlled_node_in_band(tmp_path):
    loaded = load_scenario(SCENARIO)
    sc = loaded.scenario
    assert len(sc.booster_ids) >= 3 and len(sc.monitored_ids) >= 8
    assert sc.controller.type == "rfmpc" and sc.controller.mode == "decentralized"
    normal = partition(loaded).states[0]
    controlled = [n for n in sc.monitored_ids if any(n in v for v in normal.controls.values())]
    assert len(controlled) >= 8, f"partition controls only {controlled}"

    res = api.simulate(SCENARIO, tmp_path / "run", report=False)
    k = json.loads((res.run_dir / "kpis.json").read_text())
    assert k["controller"] == "rfmpc" and k["solver"]["horizon_steps"] == 288
    assert k["steps_in_window"] >= 200                       # the whole 6-24 h window

    # the KPIs describe the EPANET trajectory: recompute the in-band share from the time series
    ts = pd.read_parquet(res.run_dir / "timeseries.parquet")
    y = ts[(ts.variable == "chlorine_mg_L") & ts.element.isin(sc.monitored_ids)]
    y = y.pivot_table(index="time_s", columns="element", values="value", observed=True)
    w0, w1 = k["evaluation_window_h"]
    y = y[(y.index >= w0 * 3600) & (y.index <= w1 * 3600)]
    for n in sc.monitored_ids:
        lo, hi = k["band_mg_L"][n]
        share = float(((y[n] >= lo - 1e-9) & (y[n] <= hi + 1e-9)).mean())
        assert share == pytest.approx(k["in_band_fraction"][n], abs=0.01), n

    bad = {n: round(k["in_band_fraction"][n], 3) for n in controlled
           if k["in_band_fraction"][n] < 0.99}
    assert not bad, f"controlled nodes below 99% in band: {bad}"
    assert k["in_band_fraction_overall"] >= 0.995
