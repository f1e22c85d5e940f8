"""The generated scenario's warm-up and its note (scenario_gen/timing.py): the note states the
real latest arrival, says when the warm-up was capped, and its --duration hint judges a whole
day after the full warm-up."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

from dwqc_cli.scenario_gen.timing import evaluation_note, horizon_for, latest_arrival, warm_up_s

ROOT = Path(__file__).resolve().parent.parent


def test_ky3_like_case_names_the_cap_and_the_duration_that_judges_a_day():
    warm, full = warm_up_s(16.6 * 3600, 86400.0)           # slowest water 16.6 h, 24 h run
    assert (warm, full) == (43200.0, 61200.0)
    note = evaluation_note(warm, full, 86400.0)
    assert "capped at half the run" in note and "arrives 5 h into" in note
    assert "--duration 41h " in note


@given(arrival=st.floats(0, 48 * 3600), duration=st.floats(2 * 3600, 96 * 3600))
def test_warm_up_and_hint_hold_for_any_arrival(arrival, duration):
    warm, full = warm_up_s(arrival, duration)
    assert full >= arrival and full - arrival < 3600.0 + 1e-6 and full >= 3600.0
    assert warm == min(duration / 2, full)
    note = evaluation_note(warm, full, duration)
    assert ("capped" in note) == (full > warm)
    m = re.search(r"--duration (\d+)h ", note)
    if duration - warm < 86400.0 - 1e-6:
        assert m and int(m.group(1)) * 3600 >= full + 86400.0 - 1e-6
    else:
        assert m is None
    hp = horizon_for(arrival, 86400.0)
    assert 3 * 3600 <= hp <= 86400.0 and (hp >= 1.25 * arrival or hp == 86400.0)


def test_latest_arrival_ignores_unheld_and_unreachable_pairs():
    delay = np.array([[3600.0, np.inf, 9000.0], [7200.0, 5400.0, 99999.0]])
    best = np.array([1, 1, 0])
    assert latest_arrival(delay, best, ["a", "b", "c"], {"a", "b"}) == 7200.0
    assert latest_arrival(delay, best, ["a", "b", "c"], {"c"}) == 9000.0
    assert latest_arrival(delay, np.array([0, 0, 0]), ["a", "b", "c"], {"b"}) == 6 * 3600.0


def test_the_span_is_cut_to_where_the_hydraulics_stop():
    from dwqc_cli.scenario_gen.timing import MIN_HORIZON_S, fit_span
    # horizon cut first
    d, h, what = fit_span(86400.0, 11 * 3600.0, 27 * 3600.0, 600.0)
    assert d == 86400.0 and d + h < 27 * 3600.0 and h >= MIN_HORIZON_S and "27.0 h" in what
    # then the duration, the horizon kept where it fits
    d, h, what = fit_span(86400.0, 11 * 3600.0, 20 * 3600.0, 600.0)
    assert d + h < 20 * 3600.0 and d >= 6 * 3600.0 and "shortened" in what
    with pytest.raises(ValueError, match="stop at 3.0 h"):
        fit_span(86400.0, 11 * 3600.0, 3 * 3600.0, 600.0)


def test_scenario_new_fits_its_span_into_the_hydraulics(tmp_path, monkeypatch):
    """A network whose hydraulics stop at 20 h (EPANET unbalanced) gets a run and look-ahead
    that end before it, with a warning, instead of a scenario that fails in simulate."""
    from dwqc_cli.scenario_gen import generator
    monkeypatch.setattr(generator, "hydraulics_stop", lambda sc, net, need: 20 * 3600.0)
    gen = generator.new_scenario(ROOT / "inp" / "Net1.inp", 2, 5, out=tmp_path / "s.yaml",
                                 baseline=False)
    sc = gen.scenario
    assert sc.time.duration + sc.controller.prediction_horizon < 20 * 3600.0
    assert any("stop at 20.0 h" in w for w in gen.warnings)
    assert sc.evaluation.end <= sc.time.duration


def test_the_control_step_is_lengthened_until_the_network_model_fits(monkeypatch):
    """A network whose path kernel would not fit the memory a run may use gets a longer
    control step (x2 until it fits, whole steps in the run), with the reason."""
    from types import SimpleNamespace

    from dwqc_cli.config import limits
    from dwqc_cli.scenario_gen import generator
    net = SimpleNamespace(n_nodes=12527)
    monkeypatch.setattr(limits, "memory_limit", lambda: 12 * 2**30)
    dt, why = generator._step_that_fits(net, 8, 86400.0, 600.0, "default")
    assert dt == 2400.0 and "lengthened from 10 min" in why
    need = limits.kernel_bytes(12527, 8, int((86400.0 + generator.LARGE_HORIZON_S) / dt))
    assert need <= 0.8 * 12 * 2**30
    # a small network keeps its step
    assert generator._step_that_fits(SimpleNamespace(n_nodes=100), 4, 86400.0, 300.0,
                                     "default") == (300.0, "default")
