"""The declared faults the plan is judged under (dwqc_cli/planning/faults.py): every start a
declared fault is replayed at, whatever its declared start, and what a replay EPANET runs
says about a schedule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwqc_cli.config.models import PipeBreak, SensorFault
from dwqc_cli.pipeline import load_checked
from dwqc_cli.planning.faults import (FAULT_EVERY_S, declared_plant_faults, fault_deficits,
                                      fault_key, fault_variants, held_under_faults)

ROOT = Path(__file__).resolve().parent.parent
DT = 300.0


@pytest.fixture(scope="module")
def thesis():
    loaded, net = load_checked(ROOT / "scenarios" / "pipe17_break.yaml")
    return loaded.scenario, net


def _break(start_h: float, hours: float | None) -> PipeBreak:
    return PipeBreak(id="b", type="pipe_break", link="17", start=start_h * 3600.0,
                     end=None if hours is None else (start_h + hours) * 3600.0)


@settings(max_examples=60, deadline=None)
@given(w0=st.integers(0, 60), n=st.integers(1, 300), start=st.floats(0.0, 40.0),
       hours=st.one_of(st.none(), st.floats(0.5, 30.0)))
def test_every_start_lies_on_the_grid_inside_the_window_whatever_the_declared_start(
        thesis, w0, n, start, hours):
    sc, _ = thesis
    nominal = sc.model_copy(update={"faults": []})
    win = np.arange(w0, w0 + n)
    got = fault_variants(nominal, (_break(start, hours),), DT, win)
    again = fault_variants(nominal, (_break(start + 1.7, hours),), DT, win)
    assert [v.faults[-1].start for v in got] == [v.faults[-1].start for v in again]
    lo_s, hi_s = win[0] * DT, (win[-1] + 1) * DT
    starts = np.array([v.faults[-1].start for v in got])
    assert starts.size >= 1 and starts[0] == pytest.approx(lo_s)
    assert np.allclose(np.diff(starts), FAULT_EVERY_S) if starts.size > 1 else True
    assert np.allclose(starts % DT, 0.0) and (starts < hi_s).all()
    for v in got:
        f = v.faults[-1]
        assert f.link == "17" and f.type == "pipe_break" and len(v.faults) == 1
        if hours is None:
            assert f.end is None
        else:
            assert f.end - f.start == pytest.approx(hours * 3600.0)
            # inside the window, but for the one start a fault longer than the window gets
            assert f.end <= hi_s + DT / 2 or starts.size == 1


def test_sensor_faults_stay_and_are_not_replayed(thesis):
    sc, _ = thesis
    sensor = SensorFault(id="s", type="sensor_fault", node="11", start=3600.0, end=7200.0,
                         kind="bias", magnitude=0.05)
    loaded_faults = [sensor, _break(8.0, 4.0)]
    assert [f.id for f in declared_plant_faults(sc.model_copy(
        update={"faults": loaded_faults}))] == ["b"]
    nominal = sc.model_copy(update={"faults": [sensor]})
    got = fault_variants(nominal, (_break(8.0, 4.0),), DT, np.arange(72, 288))
    assert got and all([f.id for f in v.faults] == ["s", "b"] for v in got)
    assert fault_variants(nominal, (), DT, np.arange(72, 288)) == []
    assert fault_variants(nominal, (_break(8.0, 4.0),), DT, np.arange(0)) == []
    # what a plan depends on: the fault without its timing, and its duration
    assert fault_key([_break(8.0, 4.0)]) == fault_key([_break(13.0, 4.0)])
    assert fault_key([_break(8.0, 4.0)]) != fault_key([_break(8.0, 3.0)])


def test_a_schedule_under_the_replays_is_judged_by_its_worst_start(thesis):
    """On the thesis network the fewest node-steps in band over the replays of a break is the
    minimum of what each replay holds, the deficits say how far out of band the worst replay
    put each node (0 where it stayed in), and the early stop returns a bound, never less."""
    from dwqc_cli.config.bands import band_arrays
    from dwqc_cli.planning.values import initial_values
    from dwqc_cli.plant.responses import run_schedule
    sc, net = thesis
    nominal = sc.model_copy(update={"faults": [], "time": sc.time.model_copy(
        update={"duration": 12 * 3600.0})})
    win = np.arange(36, 145)                      # 3 h to 12 h
    variants = fault_variants(nominal, (_break(4.0, 2.0),), DT, win)
    lo, hi = band_arrays(nominal)
    U = initial_values(nominal, net)[None, :]

    def held_of(y):
        return int(((y[win] >= lo - 1e-9) & (y[win] <= hi + 1e-9)).sum())
    each = [held_of(run_schedule(v, net, U).chlorine) for v in variants]
    assert len(each) == len(variants) >= 3
    assert held_under_faults(variants, net, U, held_of) == min(each)
    stopped = held_under_faults(variants, net, U, held_of, floor=each[0] + 1)
    assert stopped == each[0] >= min(each)
    below, above = fault_deficits(variants, net, U, (lo, hi), win)
    ys = [np.asarray(run_schedule(v, net, U).chlorine)[win] for v in variants]
    assert np.allclose(below, np.max([np.maximum(lo - y, 0).max(axis=0) for y in ys], axis=0))
    assert np.allclose(above, np.max([np.maximum(y - hi, 0).max(axis=0) for y in ys], axis=0))
    assert (below >= 0).all() and (above >= 0).all()
