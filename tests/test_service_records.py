"""The node records of the planning layer checked against runs (``confirmed_by_runs``): a node
can have two records (out of reach alone at some steps, jointly at others); each keeps its
own steps, less those a run held in band, never the other's."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dwqc_cli.config import load_scenario
from dwqc_cli.planning.service import Serviceability, _mask_of, _spans, confirmed_by_runs

ROOT = Path(__file__).resolve().parents[1]
DT = 300.0


def _record(node, reason, mask, win):
    return {"kind": "normal_state", "node": node, "reason": reason,
            "share_of_window": float(mask[win].mean()), "hours": _spans(mask[win], win, DT),
            "detail": f"node {node}: {reason}"}


def test_each_record_of_a_node_keeps_its_own_steps():
    sc = load_scenario(ROOT / "scenarios" / "normal.yaml").scenario
    K, M = 576, len(sc.monitored_ids)
    win = np.arange(int(sc.evaluation.start / DT), int(sc.evaluation.end / DT))
    node = sc.monitored_ids[2]
    j = sc.monitored_ids.index(node)
    alone = np.zeros(K, dtype=bool)
    alone[win[10]:win[40]] = True                     # out of reach on its own
    joint = np.zeros(K, dtype=bool)
    joint[win[100]:win[160]] = True                   # only together with the others
    att = np.ones((K, M), dtype=bool)
    att[:, j] = ~(alone | joint)
    recs = [_record(node, "band unattainable part of the time", alone, win),
            _record(node, "band unattainable jointly part of the time", joint, win)]
    held = np.zeros((K, M), dtype=bool)
    held[win[20]:win[30], j] = True                   # a run held part of the first span
    got = confirmed_by_runs(sc, Serviceability(records=recs, attainable=att), held, DT)
    by = {r["reason"]: r for r in got.records}
    a = _mask_of(by["band unattainable part of the time"]["hours"], win, DT)
    b = _mask_of(by["band unattainable jointly part of the time"]["hours"], win, DT)
    assert not (a & b).any()                          # never the same steps twice
    assert a.sum() == 20 and by["band unattainable part of the time"][
        "held_by_a_run_steps"] == 10
    assert b.sum() == 60 and "held_by_a_run_steps" not in by[
        "band unattainable jointly part of the time"]
    assert by["band unattainable jointly part of the time"]["share_of_window"] == (
        60 / win.size)
