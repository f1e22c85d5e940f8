"""Path analysis and partition against the thesis facts and against EPANET itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dwqc_cli.cli import app
from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import Quality
from dwqc_cli.errors import DwqcError
from dwqc_cli.hydraulics import operational_states
from dwqc_cli.partition import node_to_node, partition, path_kernel, pipe_transit
from dwqc_cli.plant import EpanetPlant, read_network

ROOT = Path(__file__).resolve().parent.parent
SC = ROOT / "scenarios"


@pytest.fixture(scope="module")
def p17():
    return partition(load_scenario(SC / "pipe17_break.yaml"))


@pytest.fixture(scope="module")
def p25():
    return partition(load_scenario(SC / "pipe25_break.yaml"))


def test_normal_state_zones(p17):
    normal = p17.states[0]
    assert normal.name == "normal" and not normal.active_faults
    assert set(normal.controls["5"]) == {"4", "6", "13"}
    assert set(normal.controls["10"]) == {"9", "11", "12"}
    assert set(normal.controls["14"]) == {"15", "16"}
    assert normal.uncontrolled == []
    assert set(normal.zone_state.values()) == {"normal"}
    # zones sharing a node form one region; 10's and 14's zones are isolated
    assert ["10"] in normal.regions and ["14"] in normal.regions


def test_pipe17_break(p17):
    st = p17.state("pipe17")
    assert st.active_faults == ("pipe17",)
    assert st.controls["10"] == ["11"]
    assert {"9", "11", "12"} <= set(st.controls["8"])
    assert st.zone_state["10"] == "disturbed"
    assert st.zone_state["14"] == "normal"
    assert "11" in st.controls["10"] and "11" in st.controls["8"]   # coupling node


def test_pipe25_break_emergency(p25):
    st = p25.state("pipe25")
    assert {"15", "16"} <= set(st.uncontrolled)
    assert not any(n in v for v in st.controls.values() for n in ("15", "16"))
    crit = {c["link"]: c for c in st.critical_pipes}
    assert "25" in crit and "14" in crit["25"]["boosters"] and crit["25"]["faulted"]
    assert st.zone_state["14"] == "emergency"
    assert any("cut off" in w for w in st.warnings)
    # pipe 25 is already critical for 14 in the normal state, but not faulted there
    ncrit = {c["link"]: c for c in p25.states[0].critical_pipes}
    assert "14" in ncrit["25"]["boosters"] and not ncrit["25"]["faulted"]


def test_transport_time_pipe14_hour_10():
    sc = load_scenario(SC / "normal.yaml").scenario
    net = read_network(sc.network)
    st = operational_states(sc, net)[0]
    rec = st.record
    sel = (rec.times >= 10 * 3600) & (rec.times < 11 * 3600)
    j = net.link_index("14")
    td_min = net.length[j] / (np.abs(rec.velocity[sel, j]) * 60)    # thesis eq. 3.31, L / v
    assert td_min.min() >= 26 and td_min.max() <= 42
    t, transit = pipe_transit(net, st, "14", tau_s=60)
    w = (t >= 10 * 3600) & (t <= 11 * 3600)
    assert np.all(np.isfinite(transit[w]))
    assert 20 * 60 <= transit[w].min() and transit[w].max() <= 42 * 60   # Lagrangian, with history


def _pulse_response(sc, net, booster, k0, nodes, n_after=30, amp=0.7):
    b = sc.booster_ids.index(booster)
    idx = [net.node_index(n) for n in nodes]
    out = []
    for pulse in (False, True):
        ys = []
        with EpanetPlant(sc, net) as p:
            p.reset()
            for k in range(k0 + n_after):
                u = np.array([x.initial for x in sc.boosters])
                if pulse and k == k0:
                    u[b] += amp
                ys.append(p.step(u).node_quality[idx])
        out.append(np.array(ys))
    return (out[1] - out[0])[k0:] / amp      # row i: control time t_{k0 + 1 + i}


def test_kernel_matches_epanet_pulse():
    """A one-step pulse at booster 5 at 10:00: EPANET's peak at 13 arrives within one control
    step of the predicted delay, and the predicted coefficients match its attenuation (2 %)."""
    base = load_scenario(SC / "normal.yaml").scenario
    sc = base.model_copy(update={"quality": Quality(tolerance=1e-4),
                                 "time": base.time.model_copy(update={"duration": 14 * 3600.0})})
    net = read_network(sc.network)
    st = operational_states(sc, net)[0]
    k0 = 120
    kern = path_kernel(net, st, sc.boosters, ["13", "6"], tau_s=60)
    resp = _pulse_response(sc, net, "5", k0, ["13", "6"])
    for n, node in enumerate(["13", "6"]):
        pair = kern.pair("5", node)
        s = pair.inj_step == k0
        pred = np.zeros(resp.shape[0])
        np.add.at(pred, pair.d[s] - 1, pair.coef[s])
        d_pred = int(np.argmax(pred)) + 1
        d_ep = int(np.argmax(resp[:, n])) + 1
        assert abs(d_pred - d_ep) <= 1, (node, d_pred, d_ep)
        assert pred.max() == pytest.approx(resp[:, n].max(), rel=0.02)
    pair = kern.pair("5", "13")
    total = pair.coef[pair.inj_step == k0].sum()
    assert total == pytest.approx(resp[:, 0].sum(), rel=0.02)
    # the kernel's decay is EPANET's: 4500 ft at ~2.4 ft/s loses about 6-7 % (thesis Fig 6.16)
    assert 0.925 <= pred.max() <= 0.965 or 0.925 <= resp[:, 0].max() <= 0.965


def test_kernel_contract():
    sc = load_scenario(SC / "normal.yaml").scenario
    net = read_network(sc.network)
    st = operational_states(sc, net)[0]
    kern = path_kernel(net, st, sc.boosters, sc.monitored_ids, n_steps=200, tau_s=150)
    t = kern.terms
    assert len(t) > 0 and (t.d >= 1).all() and (t.coef > 0).all()
    assert (t.inj_step + t.d <= kern.n_steps).all()
    g = kern.gain_matrix()
    assert g.max() <= 1.0 + 1e-6          # decay only removes chlorine
    n_min, n_max = kern.delay_set("5", "13")
    assert 1 <= n_min <= 7 <= n_max
    # SETPOINT masking: 14 resets what 5 sends on, so 5 never reaches 15
    assert len(kern.pair("5", "15")) == 0
    # the inflow rows show what 5 sends to 14 (for the activity constraint u_14 >= inflow)
    b14 = kern.boosters.index("14")
    assert (kern.inflow.row == b14).any()
    from dwqc_cli.identify.model import Terms
    assert Terms.from_kernel(kern.terms).k.size == len(t)


def test_node_to_node_chains_to_path_kernel():
    sc = load_scenario(SC / "normal.yaml").scenario
    net = read_network(sc.network)
    st = operational_states(sc, net)[0]
    n2n = node_to_node(net, st, 300.0)
    m, d, c = n2n.between("5", "13")
    assert m.size and (c <= 1.0).all()
    m2, d2, c2 = n2n.between("13", "14")
    assert m2.size
    # the direct pipe 5 -> 13 model agrees with the path kernel's main arrival
    kern = path_kernel(net, st, sc.boosters, ["13"], n_steps=200, tau_s=60)
    pair = kern.pair("5", "13")
    at = (m == 150)
    assert c[at].sum() == pytest.approx(pair.coef[pair.out_step == 150].sum(), rel=0.1, abs=0.02)


@pytest.mark.parametrize("name", ["net1", "net3"])
def test_other_networks(name):
    loaded = load_scenario(SC / f"{name}.yaml")
    res = partition(loaded)
    st = res.states[0]
    assert st.error is None
    covered = {n for v in st.controls.values() for n in v}
    for n in loaded.scenario.monitored_ids:
        assert (n in covered) != (n in st.uncontrolled)
    assert covered        # the named boosters reach something


def test_bad_ids_give_one_line_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"network: {ROOT}/inp/thesis_benchmark.inp\n"
                   "time: {duration: 4h, control_step: 5 min}\n"
                   "boosters: [5, 10]\nmonitored: [999, 4, 13]\n"
                   "evaluation: {start: 1h, end: 4h}\n")
    with pytest.raises(DwqcError) as e:
        partition(load_scenario(bad))
    assert "999" in str(e.value) and "\n" not in str(e.value)
    r = CliRunner().invoke(app, ["partition", "--scenario", str(bad)])
    assert r.exit_code == 2 and "999" in r.output and "Traceback" not in r.output


def test_disconnected_monitored_node_is_labelled(tmp_path):
    inp = ROOT / "tests" / "data" / "partition_bad_disconnected.inp"
    sc = tmp_path / "disc.yaml"
    sc.write_text(f"network: {inp}\ntime: {{duration: 4h, control_step: 5 min}}\n"
                  "boosters: [1]\nmonitored: [2, 3]\nevaluation: {start: 1h, end: 4h}\n")
    r = CliRunner().invoke(app, ["partition", "--scenario", str(sc), "--json"])
    assert r.exit_code == 0 and "Traceback" not in r.output
    st = json.loads(r.output)["states"][0]
    assert "3" in st["uncontrolled"] and "3" in st["disconnected"]
    assert st["boosters"]["1"]["controls"] == ["2"]


def test_cli_json_and_maps(tmp_path):
    r = CliRunner().invoke(app, ["partition", "-s", str(SC / "pipe17_break.yaml"), "--json",
                                 "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    names = [s["name"] for s in data["states"]]
    assert names == ["normal", "pipe17"]
    s = data["states"][1]
    assert set(s) >= {"name", "active_faults", "boosters", "zones", "regions", "uncontrolled",
                      "critical_pipes", "zone_state"}
    assert s["boosters"]["10"]["controls"] == ["11"]
    assert set(s["boosters"]["10"]["delay_min"]) >= {"11"}
    for f in ("partition.json", "partition_normal.png", "partition_pipe17.svg"):
        assert (tmp_path / f).stat().st_size > 0


def test_a_same_level_flow_cycle_is_broken_not_fatal():
    """Water going round links shorter than half a control step within one tracking interval
    (a flow reversal inside tau gives A -> B and B -> A on one level: epyt's ky10 failed
    'scenario new' on it) drops only the cycle's edges; the chain around it keeps its order."""
    import numpy as np

    from dwqc_cli.partition.reach import _acyclic, _same_level_depth
    n, nl = 4, 1
    # level 0: 0 -> 1, 1 -> 2, 2 -> 1 (a 2-cycle), 2 -> 3
    sj = np.zeros(4, dtype=np.int64)
    sn = np.array([0, 1, 2, 2])
    st_ = np.array([1, 2, 1, 3])
    assert _same_level_depth(sj, sn, st_, n, nl) is None
    keep = _acyclic(sj, sn, st_, n, nl)
    assert keep.tolist() == [True, False, False, True]
    depth = _same_level_depth(sj[keep], sn[keep], st_[keep], n, nl)
    assert depth is not None and depth[1] == 1 and depth[3] == 1
