"""The two controllability routes (full path kernel, per-booster reach) agree; the linear-time
critical-pipe search agrees with removing every link in turn."""

from __future__ import annotations

from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.hydraulics import operational_states
from dwqc_cli.partition import partition, path_kernel, reach
from dwqc_cli.partition.zones import critical_links
from dwqc_cli.plant import read_network

SC = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.fixture(scope="module")
def both():
    loaded = load_scenario(SC / "pipe17_break.yaml")
    net = read_network(loaded.scenario.network)
    states = operational_states(loaded, net)
    return (partition(loaded, net, states=states, method="kernel"),
            partition(loaded, net, states=states, method="reach"))


@pytest.mark.parametrize("state", ["normal", "pipe17"])
def test_routes_agree_on_benchmark(both, state):
    k, r = both[0].state(state), both[1].state(state)
    assert k.method == "kernel" and r.method == "reach"
    assert k.controls == r.controls
    assert k.zones == r.zones and k.regions == r.regions and k.uncontrolled == r.uncontrolled
    assert k.zone_state == r.zone_state and k.critical_pipes == r.critical_pipes
    for b, nodes in k.delay_min.items():
        assert set(nodes) == set(r.delay_min[b]), b
        for n, (lo, hi) in nodes.items():
            rlo, rhi = r.delay_min[b][n]
            assert rlo == lo, (b, n)                 # first arrival: the same control step
            assert lo <= rhi <= hi + 1e-9, (b, n)    # tracking only narrows the tail
            assert r.impact[b][n] == pytest.approx(k.impact[b][n], abs=2e-3)
            assert r.share[b][n] == pytest.approx(k.share[b][n], abs=0.02)


def test_reach_gain_is_kernel_gain_summed():
    loaded = load_scenario(SC / "normal.yaml")
    sc = loaded.scenario
    net = read_network(sc.network)
    st = operational_states(loaded, net)[0]
    kern = path_kernel(net, st, sc.boosters, sc.monitored_ids, n_steps=200, tau_s=150)
    rc = reach(net, st, sc.boosters, sc.monitored_ids, n_steps=200, tau_s=150)
    g_k, g_r = kern.gain_matrix(), rc.gain_matrix()
    assert g_r.shape == g_k.shape
    assert np.abs(g_r - g_k).max() < 5e-3          # kernel prunes at 1e-6 per column
    # delay sets: same first arrival, never a wider range
    for b in ("5", "10", "14"):
        for n in ("13", "11", "15"):
            dk, dr = kern.delay_set(b, n, steps=(72, 200)), rc.delay_set(b, n, steps=(72, 201))
            assert (dk is None) == (dr is None), (b, n)
            if dk:
                assert dr[0] == dk[0] and dr[1] <= dk[1], (b, n, dk, dr)


def _brute_critical(net, boosters, zones):
    """Remove each link in turn; list it when b or all of b's zone lose every source."""
    src = {i for i, t in enumerate(net.node_types) if t in ("reservoir", "tank")}
    edges = [(int(a), int(b), j) for j, (a, b) in enumerate(net.link_nodes)
             if not (net.initial_status[j] == 0 and net.link_types[j] == "pipe")]
    out = {}
    for a0, b0, j0 in edges:
        g = nx.MultiGraph()
        g.add_nodes_from(range(net.n_nodes))
        g.add_edges_from((a, b) for a, b, j in edges if j != j0)
        fed = set()
        for comp in nx.connected_components(g):
            if comp & src:
                fed |= comp
        was = nx.node_connected_component(nx.MultiGraph([(a, b) for a, b, _ in edges]), a0)
        if not (was & src):
            continue
        hit = [b for b in boosters if net.node_index(b) not in fed or
               (zones.get(b) and all(net.node_index(x) not in fed for x in zones[b]))]
        if hit:
            out[net.link_ids[j0]] = hit
    return out


@pytest.mark.parametrize("name", ["normal", "net3"])
def test_critical_links_match_brute_force(name):
    loaded = load_scenario(SC / f"{name}.yaml")
    net = read_network(loaded.scenario.network)
    boosters = loaded.scenario.booster_ids
    res = partition(loaded, net)
    zones = res.states[0].controls
    fast = {c["link"]: c["boosters"] for c in critical_links(net, boosters, zones)}
    assert fast == _brute_critical(net, boosters, zones)
    if name == "normal":
        assert "14" in fast["25"]


def test_step_gains_dense_batches_match_sparse(monkeypatch):
    """Booster selection's gains: the dense route (in column batches) equals the sparse one."""
    import sys
    rmod = sys.modules["dwqc_cli.partition.reach"]
    from dwqc_cli.partition import step_gains
    loaded = load_scenario(SC / "normal.yaml")
    net = read_network(loaded.scenario.network)
    st = operational_states(loaded, net)[0]
    cands = [n for n, t in zip(net.node_ids, net.node_types) if t == "junction"]
    mon = loaded.scenario.monitored_ids
    monkeypatch.setattr(rmod, "GAIN_BATCH", 8)          # 4 batches of 8 columns
    dense = step_gains(net, st, cands, mon, control_step_s=300, tau_s=150)
    sparse = step_gains(net, st, cands, mon, control_step_s=300, tau_s=150, dense=False)
    assert dense.shape == sparse.shape
    assert np.abs(dense - sparse).max() < 1e-4


def test_delay_range_narrows_where_the_earliest_component_faded():
    """Arrival tracking may keep the latest significant component of a booster's water at a
    node while the earliest faded below the threshold at every step (exnet-3's booster 41:
    `dwqc partition` printed a delay of '140--inf'): the node's delay range is then d_min
    alone, never minus infinity."""
    from types import SimpleNamespace

    from dwqc_cli.partition.zones import controllability
    gain = np.full((1, 2, 4), 0.5)
    dmin = np.array([[[np.nan, 3, 4, 5], [np.nan, 2, 2, 2]]], float)
    dmax = np.array([[[np.nan, np.nan, np.nan, np.nan], [np.nan, 6, 7, 8]]], float)
    k = SimpleNamespace(gain_matrix=lambda: gain, delays=lambda: (dmin, dmax),
                        control_step_s=600.0, boosters=["b"], targets=["n1", "n2"])
    _, delays, _, _ = controllability(k, (0, 4))
    assert delays["b"]["n1"] == (30.0, 30.0)          # 3 steps of 10 min, d_min alone
    assert delays["b"]["n2"] == (20.0, 80.0)
