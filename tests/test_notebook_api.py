"""The notebook API: ``dwqc_cli.run`` returns frames indexed by time (a TimedeltaIndex), with
the .inp's text ids as columns, the monitored nodes and the boosters apart, the band attached,
the uncontrolled and constant-dosing runs as the same frames, and plot helpers that draw
against a time axis (matplotlib's Agg backend, no display)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

import dwqc_cli  # noqa: E402

from conftest import ROOT  # noqa: E402

SHORT = {"time.duration": "3h", "evaluation.start": "1h", "evaluation.end": "3h",
         "controller.prediction_horizon": "1h", "controller.control_horizon": "1h"}


@pytest.fixture(scope="module")
def r():
    """scenarios/normal.yaml (RFMPC on the benchmark), shortened to 3 h for the test's time."""
    return dwqc_cli.run(ROOT / "scenarios" / "normal.yaml", overrides=SHORT)


def test_frames_are_indexed_by_time_with_the_inps_text_ids(r):
    chl = r.node["chlorine_mg_L"]
    assert isinstance(chl.index, pd.TimedeltaIndex) and chl.index.name == "time"
    dt = float(r.scenario.time.control_step)
    assert (chl.index[1] - chl.index[0]) == pd.Timedelta(seconds=dt)
    assert chl.index[-1] == pd.Timedelta(hours=3)
    assert all(type(c) is str for c in chl.columns) and "9" in chl.columns
    # the .inp's own ids, as EPANET reads them (not numbers, not positions)
    assert set(r.monitored.columns) == set(r.scenario.monitored_ids) <= set(r.network.node_ids)
    assert list(r.boosters.columns) == r.scenario.booster_ids
    assert set(r.link["flow"].columns) == set(r.network.link_ids)
    for frame in (*r.node.values(), *r.link.values(), r.monitored, r.boosters):
        assert isinstance(frame.index, pd.TimedeltaIndex)
        assert frame.dtypes.map(lambda d: d == np.float64).all()
    # the monitored frame is what the KPIs score: its minimum is kpis.json's
    win = (r.monitored.index >= pd.Timedelta(hours=1)) & (r.monitored.index <= pd.Timedelta(hours=3))
    assert r.monitored.loc[win, "9"].min() == pytest.approx(r.kpis["chlorine_mg_L"]["9"]["min"])
    # boosters' set values are what the record applied, and the booster rows of the chlorine
    # frame are the recorded chlorine at those nodes
    assert np.array_equal(r.boosters.to_numpy(), r.record.injection)
    roles = r.roles
    assert roles["9"] == "monitored" and roles[r.scenario.booster_ids[0]] == "booster"
    assert set(roles.index) == set(chl.columns)


def test_band_baseline_and_constant_are_attached(r):
    band = r.band
    assert list(band.index) == r.scenario.monitored_ids
    assert band.loc["9", "low"] == 0.25 and band.loc["9", "high"] == 0.35
    sz = r.kpis["safety_zone_mg_L"]["9"]
    assert band.loc["9", "safety_zone"] == pytest.approx(sz) and sz > 0
    assert band.loc["9", "tight_low"] == pytest.approx(0.25 + sz)
    for other, label in ((r.baseline, "uncontrolled"), (r.constant, "constant dosing")):
        assert other is not None and other.label == label
        oc = other.node["chlorine_mg_L"]
        assert oc.index.equals(r.node["chlorine_mg_L"].index)
        assert list(oc.columns) == list(r.node["chlorine_mg_L"].columns)
        assert other.band.equals(band)
    # the constant run holds every booster at its initial value; the controller moves them
    init = [b.initial for b in r.scenario.boosters]
    assert np.allclose(r.constant.boosters.iloc[:-1].to_numpy(), init)
    assert not np.allclose(r.boosters.iloc[:-1].to_numpy(), init)
    # its KPIs are kpis.json's constant_dosing ones
    assert r.constant.kpis["in_band_fraction_overall"] == pytest.approx(
        r.kpis["constant_dosing"]["in_band_fraction_overall"])


def test_plot_draws_against_a_time_axis(r):
    ax = r.node["chlorine_mg_L"]["9"].plot()
    line = ax.get_lines()[0]
    assert len(line.get_xdata()) == len(r.record.times)
    np.testing.assert_allclose(line.get_ydata(), r.monitored["9"].to_numpy())
    ax.figure.canvas.draw()
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    assert labels and all(":" in s for s in labels), labels     # h:mm:ss, not 0-10800 s
    plt.close(ax.figure)


def test_plot_helpers_draw_band_faults_and_the_yardsticks(r, tmp_path):
    ax = r.plot_chlorine(["9", "12"])
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert {"9 (controlled)", "12 (controlled)", "9 (uncontrolled)",
            "9 (constant dosing)"} <= set(labels)
    spans = [(p.get_y(), p.get_y() + p.get_height()) for p in ax.patches]
    assert any(np.allclose(s, (0.25, 0.35)) for s in spans), spans     # the band, shaded
    assert r.faults.empty and list(r.faults.columns) == ["type", "start", "end"]
    ax.figure.canvas.draw()
    assert ax.get_ylabel() == "chlorine (mg/L)"
    assert all(":" in t.get_text() for t in ax.get_xticklabels() if t.get_text())
    ax.figure.savefig(tmp_path / "c.png")
    plt.close(ax.figure)
    ax = r.plot_boosters()
    assert len(ax.get_lines()) == len(r.scenario.boosters)
    assert "mg/L" in ax.get_ylabel()
    plt.close(ax.figure)
    with pytest.raises(KeyError, match="not recorded"):
        r.plot_chlorine(["no-such-node"])


def test_fault_windows_are_drawn_where_the_fault_is():
    r = dwqc_cli.run(ROOT / "scenarios" / "pipe17_break.yaml",
                     overrides={"time.duration": "13h", "evaluation.end": "13h"})
    f = r.faults
    assert list(f.index) == ["pipe17"] and f.loc["pipe17", "type"] == "pipe_break"
    assert f.loc["pipe17", "start"] == pd.Timedelta(hours=10)
    ax = r.plot_chlorine(["9"], compare=False)
    x = ax.get_lines()[0].get_xdata(orig=False)     # as plotted (converted units)
    t = r.node["chlorine_mg_L"].index
    span = [p for p in ax.patches if p.get_label() == "fault"]
    assert len(span) == 1
    x0, x1 = span[0].get_x(), span[0].get_x() + span[0].get_width()
    # the span covers 10:00-12:00 on the line's own x values
    assert x0 == pytest.approx(x[list(t).index(pd.Timedelta(hours=10))])
    assert x1 == pytest.approx(x[list(t).index(pd.Timedelta(hours=12))])
    plt.close(ax.figure)
