"""DSSRFMPC closed loop on synthetic per-state models of the benchmark's boosters and nodes
(plant = the model of the plant's current state; no EPANET): supervisor timeline of thesis 6.4,
booster 8 taking over 9 and 12, emergency strategies, soft vs hard switching, outputs."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import RFMPCSettings
from dwqc_cli.control import ControllerInputs, StateInfo, build_controller
from dwqc_cli.control.dssrfmpc import DSSRFMPC
from dwqc_cli.identify.model import StateModel, Terms

from conftest import SCENARIOS

BOOSTERS = ("2", "5", "8", "10", "14", "20", "25", "24")
NODES = ("3", "4", "6", "7", "9", "11", "12", "13", "15", "16", "22", "23", "27")
NORMAL = {"2": ["3", "7"], "5": ["4", "6", "13"], "10": ["9", "11", "12"], "14": ["15", "16"],
          "20": ["22", "23", "27"]}
PIPE17 = {**NORMAL, "10": ["11"], "8": ["9", "12"]}
PIPE25 = {k: v for k, v in NORMAL.items() if k != "14"}
N_STEPS = 14 * 12 + 40


def _model(controls: dict, state: str, n_steps: int = N_STEPS) -> StateModel:
    N_STEPS = n_steps
    k = np.arange(N_STEPS)
    K, R, B, D, V = [], [], [], [], []
    for b, nodes in controls.items():
        for j, n in enumerate(nodes):
            for s, w in ((2 + j, 0.5), (3 + j, 0.4)):        # delay 2-4 steps, gain 0.9
                K.append(k[s:]); R.append(np.full(N_STEPS - s, NODES.index(n)))
                B.append(np.full(N_STEPS - s, BOOSTERS.index(b))); D.append(np.full(N_STEPS - s, s))
                V.append(np.full(N_STEPS - s, w))
    kk, rr, bb, dd, vv = (np.concatenate(a) for a in (K, R, B, D, V))
    terms = Terms(kk, rr, bb, dd, vv, vv * 0.97, vv * 1.03)
    free = np.full((N_STEPS, len(NODES)), 0.02)
    return StateModel(state=state, boosters=BOOSTERS, booster_types=("SETPOINT",) * 8, nodes=NODES,
                      control_step_s=300.0, n_steps=N_STEPS, terms=terms, free=free,
                      free_lo=free * 0.97, free_hi=free * 1.03, inflow_terms=Terms.empty(),
                      inflow_free=None, metadata={"synthetic": True})


def _info(name, faults, controls, zone_state, uncontrolled=(), disconnected=()):
    return StateInfo(name=name, faults=frozenset(faults), controls=controls, influence=controls,
                     disconnected=list(disconnected),
                     zone_state=zone_state, uncontrolled=list(uncontrolled))


def _run(scenario_name: str, hours: float = 13.0, pipe25=(PIPE25, ("15", "16"), ("14", "15", "16")),
         network=None,
         **ctrl) -> tuple[DSSRFMPC, np.ndarray, np.ndarray]:
    sc = load_scenario(SCENARIOS / f"{scenario_name}.yaml").scenario
    c = RFMPCSettings(**{"mode": "distributed", "prediction_horizon": 3600, "control_horizon": 3600,
                           "move_blocking": 3, "head_blocking": 0, "agents": "zone", "feasibility_every": 0,
                           "solver_tolerance": 1e-5, **ctrl})
    sc = sc.model_copy(update={"controller": c})
    zs = {b: "normal" for b in NORMAL}
    models = {"normal": _model(NORMAL, "normal")}
    states = [_info("normal", (), NORMAL, zs)]
    if "pipe17" in [f.id for f in sc.faults]:
        models["pipe17"] = _model(PIPE17, "pipe17")
        states.append(_info("pipe17", ("pipe17",), PIPE17, {**zs, "10": "disturbed", "2": "disturbed"}))
    if "pipe25" in [f.id for f in sc.faults]:
        models["pipe25"] = _model(pipe25[0], "pipe25")
        states.append(_info("pipe25", ("pipe25",), pipe25[0], {**zs, "14": "emergency"},
                            list(pipe25[1]), *pipe25[2:]))
    ctrl_ = build_controller(sc, network, ControllerInputs(models=models, states=states))
    assert isinstance(ctrl_, DSSRFMPC) or c.mode != "distributed"
    faults = [f for f in sc.faults]
    K = int(hours * 12)
    u_hist = np.zeros((K + 1, 8))
    ys = np.zeros((K + 1, len(NODES)))
    u = np.full(8, 0.3)
    for k in range(K + 1):
        t = k * 300.0
        on = frozenset(f.id for f in faults if f.start <= t < (f.end or 1e18))
        plant = models["+".join(sorted(on))] if on else models["normal"]
        y = plant.simulate(u_hist[:max(k, 1)])[k] if k else plant.free[0]
        ys[k] = y
        meas = SimpleNamespace(injection=u, chlorine=np.array([y[NODES.index(n)] for n in sc.monitored_ids]))
        u = ctrl_.make_step(t, meas)
        u_hist[k] = u[[sc.booster_ids.index(b) for b in BOOSTERS]]
    return ctrl_, u_hist, ys


def _row(ctrl, zone, h, m=0):
    t = h * 3600.0 + m * 60.0
    return next(r for r in ctrl.supervisor_rows if r["zone"] == zone and r["time_s"] == t)


@pytest.fixture(scope="module")
def soft():
    return _run("pipe17_break", switching={"mode": "soft"})


def test_pipe17_timeline_and_booster_8_takes_over(soft):
    ctrl, u, ys = soft
    r = lambda h, m=0: _row(ctrl, "10", h, m)  # noqa: E731
    assert r(10)["state"] == "normal" and r(10)["phase"] == "steady"
    assert r(10, 5)["state"] == "disturbed" and r(10, 5)["phase"] == "hold"
    assert r(10, 10)["phase"] == "blend" and r(10, 10)["omega"] == pytest.approx(1 / 3)
    assert r(10, 15)["omega"] == pytest.approx(2 / 3)
    assert r(10, 20)["phase"] == "steady" and r(10, 20)["controller"] == "pipe17"
    assert r(12, 5)["state"] == "normal" and r(12, 5)["phase"] == "hold"
    assert r(12, 20)["controller"] == "normal"
    # booster 8: idle in normal, a controller of its own (9, 12) in the disturbed state
    assert _row(ctrl, "8", 9)["controller"] == "idle"
    assert _row(ctrl, "8", 11)["controller"] == "pipe17"
    assert _row(ctrl, "8", 13)["controller"] == "idle"
    k11 = 11 * 12
    assert abs(u[k11, BOOSTERS.index("8")] - 0.3) > 1e-3       # booster 8 acts
    # every monitored node in band from 2 h on (plant = model), transients included
    late = ys[24:]
    assert np.all((late >= 0.25 - 1e-3) & (late <= 0.35 + 1e-3))
    s = ctrl.summary()
    assert s["cooperation_iterations_median"] <= 5


def test_soft_switching_moves_boosters_less_than_hard(soft):
    hard = _run("pipe17_break", switching={"mode": "hard"})
    def max_jump(u):
        w = slice(int(9.5 * 12), int(10.5 * 12) + 1)
        return np.abs(np.diff(u[w], axis=0)).max()
    assert max_jump(soft[1]) <= max_jump(hard[1]) + 1e-6
    assert any(e.get("switching") == "hard" for e in hard[0].supervisor.events)


@pytest.mark.parametrize("strategy,value", [("off", 0.0), ("constant", 0.2), ("hold", None)])
def test_emergency_zone_applies_the_strategy_others_stay_normal(strategy, value):
    ctrl, u, ys = _run("pipe25_break", hours=12.0, emergency={"strategy": strategy, "value": value},
                       switching={"mode": "hard"})
    j = BOOSTERS.index("14")
    k = 11 * 12
    assert _row(ctrl, "14", 11)["state"] == "emergency"
    if strategy == "hold":
        assert u[k, j] == pytest.approx(u[10 * 12, j], abs=1e-9)
    else:
        assert u[k, j] == pytest.approx(value)
    assert all(_row(ctrl, z, 11)["state"] == "normal" for z in ("2", "5", "10", "20"))
    un = {r["node"]: r for r in ctrl.unserved()}
    assert set(un) == {"15", "16"}
    assert un["15"]["from_h"] == pytest.approx(10 + 5 / 60) and un["15"]["duration_h"] > 1.9


def test_emergency_booster_with_an_intact_path_keeps_serving_its_nodes():
    """Pipe 25's break cuts node 16 off but booster 14's water still reaches 15: the zone is
    in emergency (16 is served by nobody), yet 14 keeps controlling 15 with its zone QP on the
    fault-state model instead of going to the 'off' strategy (no injection: 15 would fall to
    the free response, 0.02 mg/L)."""
    cut = ({**PIPE25, "14": ["15"]}, ("16",), ("16",))
    ctrl, u, ys = _run("pipe25_break", hours=12.0, pipe25=cut, switching={"mode": "hard"})
    j = BOOSTERS.index("14")
    assert _row(ctrl, "14", 11)["state"] == "emergency"
    assert _row(ctrl, "14", 11)["controller"] == "pipe25"          # its QP, not emergency:off
    assert u[11 * 12, j] > 0.2
    fault = ys[int(10.75 * 12):12 * 12, NODES.index("15")]          # after the switch settles
    assert np.all((fault >= 0.25 - 1e-3) & (fault <= 0.35 + 1e-3))
    un = {r["node"] for r in ctrl.unserved()}
    assert un == {"16"}                         # the cut-off node is still reported unserved


def test_emergency_booster_whose_path_is_intact_holds_instead_of_off():
    """Booster 14 controls nothing in the fault state (15 and 16 are served by nobody), but
    neither it nor its zone is cut off from the sources (the partition's cut-off nodes): with
    the 'off' strategy it keeps the value it applied before the fault instead of going to no
    injection; cut off (14, 15, 16 disconnected, pipe 25's break on the benchmark), off."""
    ctrl, u, ys = _run("pipe25_break", hours=12.0, pipe25=(PIPE25, ("15", "16"), ()),
                       emergency={"strategy": "off"}, switching={"mode": "hard"})
    j = BOOSTERS.index("14")
    assert _row(ctrl, "14", 11)["controller"] == "emergency:off+hold"
    assert u[11 * 12, j] == pytest.approx(u[10 * 12, j], abs=1e-9) and u[11 * 12, j] > 0.2
    ctrl, u, _ = _run("pipe25_break", hours=12.0, emergency={"strategy": "off"},
                      switching={"mode": "hard"})
    assert u[11 * 12, j] == pytest.approx(0.0)                    # path cut: off


def test_outputs_states_parquet_and_kpis(soft):
    ctrl = soft[0]
    out = ctrl.outputs()            # the records, handed to the pipeline once after the run
    df, meta = out.tables["states.parquet"]
    assert {"time_s", "zone", "state", "controller", "omega", "iterations"} <= set(df.columns)
    assert meta["units"]["time_s"] == "s"
    k = {**out.kpis, "solver": out.solver}
    ev = k["switching_events"]
    assert any(e["event"] == "switch" and e["zone"] == "10" and e["to"] == "disturbed" for e in ev)
    assert k["operational_state_events"][0]["time_h"] == pytest.approx(10 + 5 / 60)
    assert "unserved_nodes" in k and "cooperation_iterations_median" in k["solver"]


def test_auto_safety_zone_is_resolved_once_per_node_and_used_by_every_qp():
    ctrl, _, _ = _run("pipe17_break", hours=0.5, safety_zone="auto")
    sz = ctrl.safety_zone
    # the synthetic models' +-3 % boxes: every node alike, far from the 0.03 default
    assert set(sz) == set(NODES) and all(0 < v < 0.02 for v in sz.values())
    assert ctrl.stats["safety_zone_mg_L"] == sz
    for st in ctrl.sets.values():
        for qp in st.qps.values():
            if qp is not None:
                assert np.allclose(qp.lo_t - qp.band_lo, [sz[n] for n in qp.zone.nodes])
                assert np.allclose(qp.band_hi - qp.hi_t, [sz[n] for n in qp.zone.nodes])
