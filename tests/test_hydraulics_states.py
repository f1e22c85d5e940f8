"""Operational states: which fault sets a scenario implies, caching, failures labelled."""

from __future__ import annotations

from pathlib import Path

from dwqc_cli.config import load_scenario
from dwqc_cli.hydraulics import operational_states
from dwqc_cli.hydraulics.states import fault_groups
from dwqc_cli.plant import read_network

SC = Path(__file__).resolve().parent.parent / "scenarios"


def test_overlapping_faults_give_a_joint_state(tmp_path):
    base = load_scenario(SC / "pipe17_break.yaml").scenario
    f17 = base.faults[0]
    f25 = f17.model_copy(update={"id": "pipe25", "link": "25", "start": 11 * 3600.0,
                                 "end": 13 * 3600.0})
    f14 = f17.model_copy(update={"id": "pipe14", "link": "14", "start": 20 * 3600.0, "end": None})
    groups = [tuple(f.id for f in g) for g in fault_groups([f17, f25, f14])]
    assert ("pipe17",) in groups and ("pipe25",) in groups and ("pipe14",) in groups
    assert any(set(g) == {"pipe17", "pipe25"} for g in groups)
    assert not any(set(g) >= {"pipe17", "pipe14"} for g in groups)


def test_states_cached_and_faults_change_flows():
    loaded = load_scenario(SC / "pipe17_break.yaml")
    net = read_network(loaded.scenario.network)
    a = operational_states(loaded, net)
    b = operational_states(loaded, net)
    assert [s.name for s in a] == ["normal", "pipe17"]
    assert a[1] is b[1]                          # cached (keyed by .inp hash + fault set)
    j = net.link_index("17")
    assert abs(a[0].record.flow[:, j]).max() > 0.1
    assert abs(a[1].record.flow[:, j]).max() == 0.0     # held broken for the whole horizon
    assert a[1].key != a[0].key


def test_isolating_break_is_labelled_not_raised():
    loaded = load_scenario(SC / "pipe25_break.yaml")
    st = operational_states(loaded)[1]
    assert st.ok
    assert {"14", "15", "16"} <= set(st.disconnected)
    assert st.isolated[:, read_network(loaded.scenario.network).node_index("15")].all()
