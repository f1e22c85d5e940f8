"""Boosters that pass no water hold their set-point (control/actuators.py): the idle test on
link flows, and on EPANET itself — Net3's Lake pump 10 runs 1-15 h ([CONTROLS]), so node 10
passes water then and none after."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dwqc_cli import pipeline
from dwqc_cli.control.actuators import IDLE_SHARE, IdleHold
from dwqc_cli.plant.epanet_plant import EpanetPlant

ROOT = Path(__file__).resolve().parent.parent


def test_a_booster_whose_links_are_still_holds_its_last_value():
    links = np.array([[0, 1], [1, 2], [3, 4], [4, 5]])
    hold = IdleHold(links, np.array([1, 4]), ["b1", "b4"])
    flow = np.array([5.0, 5.0, 0.0, 1e-9])
    assert hold.idle(flow).tolist() == [False, True]
    u = hold.apply(np.array([0.5, 0.9]), np.array([0.3, 0.35]), flow)
    assert u.tolist() == [0.5, 0.35] and hold.held_steps == {"b4": 1}
    # a trickle above IDLE_SHARE of the median flow is water: the set-point acts on it
    flow2 = np.array([5.0, 5.0, 3 * IDLE_SHARE * 5.0, 0.0])
    assert hold.idle(flow2).tolist() == [False, False]
    # unknown flows (a flow sensor out) never hold
    assert hold.idle(np.array([5.0, 5.0, np.nan, 0.0])).tolist() == [False, False]
    assert hold.idle(None).tolist() == [False, False]


def test_net3_lake_pump_node_is_idle_exactly_while_the_pump_is_off():
    loaded, net = pipeline.load_checked(ROOT / "scenarios" / "net3.yaml")
    sc = loaded.scenario
    hold = IdleHold.of(net, ["10"])
    dt = float(sc.time.control_step)
    idle_at = {}
    with EpanetPlant(sc, net) as plant:
        meas = plant.reset()
        u = np.array([b.initial for b in sc.boosters])
        while meas.time_s < 24 * 3600 - 1 and not plant.finished:
            idle_at[meas.time_s] = bool(hold.idle(meas.flow)[0])
            meas = plant.step(u)
    on = [v for t, v in idle_at.items() if 1.2 * 3600 < t < 14.8 * 3600]
    off = [v for t, v in idle_at.items() if 15.2 * 3600 < t < 23.8 * 3600]
    assert on and off and len(idle_at) >= 24 * 3600 / dt - 1
    assert not any(on) and all(off)
