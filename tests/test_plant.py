"""The plant adapter against EPANET itself, and faults switched in time."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import ConstantSettings
from dwqc_cli.control import build_controller
from dwqc_cli.plant import EpanetPlant, plain_epanet_quality, read_network
from dwqc_cli.simulate import run_closed_loop

from conftest import INP, REFERENCE_INP, ROOT, SCENARIOS


def _run(name: str, **update):
    """Closed loop of a shipped scenario with boosters held constant (plant behaviour only)."""
    sc = load_scenario(SCENARIOS / f"{name}.yaml").scenario
    if sc.controller.type != "none":
        update.setdefault("controller", ConstantSettings())
    if update:
        sc = sc.model_copy(update=update)
    net = read_network(sc.network)
    return run_closed_loop(sc, net, build_controller(sc, net))


@pytest.fixture(scope="module")
def baseline():
    return _run("baseline")


def test_benchmark_inp_is_the_reference_copy():
    if REFERENCE_INP.exists():
        assert INP.read_bytes() == REFERENCE_INP.read_bytes()


def test_network_facts():
    net = read_network(INP)
    assert (net.node_types.count("junction"), net.node_types.count("reservoir"),
            net.node_types.count("tank")) == (25, 3, 4)
    assert (net.link_types.count("pipe"), net.link_types.count("pump")) == (39, 3)
    assert net.flow_units == "MGD" and net.has_chlorine and net.duration_s == 48 * 3600
    assert net.link_ends("17") == ("2", "10") and net.link_ends("25") == ("13", "14")
    assert net.sources["5"][:2] == ("SETPOINT", 0.3)


def test_baseline_closed_loop_is_epanet_itself(baseline):
    """controller: none reproduces a plain solveH + quality run to 1e-6 mg/L at every node."""
    t, y = plain_epanet_quality(INP, list(baseline.quality_nodes))
    idx = np.searchsorted(t, baseline.times)
    assert np.array_equal(t[idx], baseline.times)
    assert baseline.times[-1] == 48 * 3600 and len(baseline.times) == 577
    assert np.abs(y[idx] - baseline.node_quality).max() < 1e-6


def test_baseline_kpis_match_the_measured_reference(tmp_path):
    res = api.simulate(SCENARIOS / "baseline.yaml", tmp_path / "run", report=False)
    k = res.kpis
    assert k["evaluation_window_h"] == [6.0, 30.0]
    assert abs(k["in_band_fraction_overall"] - 0.76) < 0.02
    reference = {"3": 0.98, "4": 0.95, "6": 1.00, "7": 0.38, "9": 0.89, "11": 0.90, "12": 0.02,
                 "13": 1.00, "15": 0.79, "16": 0.66, "22": 0.62, "23": 0.75, "27": 0.88}
    for node, share in reference.items():
        assert abs(k["in_band_fraction"][node] - share) <= 0.05, node
    assert k["chlorine_injected_kg"] > 0
    for f in ("timeseries.parquet", "kpis.json", "scenario.resolved.yaml", "manifest.json"):
        assert (res.run_dir / f).is_file()
    df = pd.read_parquet(res.run_dir / "timeseries.parquet")
    assert set(df.columns) == {"time_s", "element", "element_type", "role", "variable", "value"}
    assert {"chlorine_mg_L", "injection_mg_L", "flow", "pressure"} <= set(df["variable"].astype(str))
    # the resolved scenario is itself a valid scenario that reproduces the run
    again = load_scenario(res.run_dir / "scenario.resolved.yaml").scenario
    assert again.controller.type == "none" and again.time.duration == 172800.0


def _flow(rec, link):
    return rec.flow[:, rec.network.link_index(link)]


def test_pipe17_break_closes_the_pipe_for_its_span():
    rec = _run("pipe17_break")
    q = _flow(rec, "17")
    during = (rec.times >= 10 * 3600) & (rec.times < 12 * 3600)
    assert np.all(q[during] == 0.0)
    assert np.all(np.abs(q[~during]) > 1e-3)
    assert [(e[0], e[2]) for e in rec.fault_events] == [(36000.0, "on"), (43200.0, "off")]


def test_pump_failure_stops_the_pump_for_its_whole_span():
    rec = _run("pump201_failure")
    q = _flow(rec, "201")
    during = (rec.times >= 10 * 3600) & (rec.times < 13 * 3600)
    assert np.all(np.abs(q[during]) < 1e-6)
    assert np.all(q[~during] > 0.1)  # the speed pattern did not reopen it early, and repair works


def test_valve_and_leak_faults_change_the_hydraulics():
    normal = _run("normal")
    valve = _run("valve22_stuck")
    leak = _run("pipe14_leak")
    w = (normal.times >= 10 * 3600) & (normal.times < 14 * 3600)
    assert np.abs(_flow(valve, "22")[w]).mean() < 0.8 * np.abs(_flow(normal, "22")[w]).mean()
    assert np.allclose(_flow(valve, "22")[~w & (normal.times < 10 * 3600)],
                       _flow(normal, "22")[~w & (normal.times < 10 * 3600)])
    wl = (normal.times >= 10 * 3600) & (normal.times < 16 * 3600)
    assert (_flow(leak, "14")[wl] > _flow(normal, "14")[wl] + 1e-3).all()


def test_sensor_fault_changes_the_measurement_not_the_plant():
    normal = _run("normal")
    faulty = _run("sensor11_bias")
    k = normal.scenario.monitored_ids.index("11")
    assert np.array_equal(normal.chlorine, faulty.chlorine)
    during = (faulty.times >= 10 * 3600) & (faulty.times < 16 * 3600)
    diff = faulty.chlorine_measured[:, k] - faulty.chlorine[:, k]
    assert np.allclose(diff[during], 0.05) and np.all(diff[~during] == 0)


def test_booster_failure_and_sensor_dropout(write_scenario):
    p = write_scenario("""
        extends: %s
        faults:
          - {id: b5, type: booster_failure, node: 5, mode: "off", start: "2:00", end: "4:00"}
          - {id: s13, type: sensor_fault, node: 13, kind: dropout, start: "1:00", end: "2:00"}
        time: {duration: 6h}
        """ % (SCENARIOS / "normal.yaml"))
    sc = load_scenario(p).scenario.model_copy(update={"controller": ConstantSettings()})
    net = read_network(sc.network)
    rec = run_closed_loop(sc, net, build_controller(sc, net))
    u5 = rec.injection[:, sc.booster_ids.index("5")]
    off = (rec.times >= 2 * 3600) & (rec.times < 4 * 3600)
    assert np.all(u5[off] == 0.0) and np.all(u5[~off][:-1] == 0.3)
    k = sc.monitored_ids.index("13")
    drop = (rec.times >= 3600) & (rec.times < 7200)
    assert np.isnan(rec.chlorine_measured[drop, k]).all()
    assert not np.isnan(rec.chlorine[:, k]).any()


def test_plant_drives_setpoint_boosters():
    """A SETPOINT booster's node leaves at max(setpoint, inflow): with 0.6 at node 5, node 5 reads 0.6."""
    sc = load_scenario(SCENARIOS / "normal.yaml").scenario
    sc = sc.model_copy(update={"time": sc.time.model_copy(update={"duration": 7200.0})})
    with EpanetPlant(sc) as plant:
        plant.reset()
        u = np.full(8, 0.3)
        u[1] = 0.6
        for _ in range(6):
            m = plant.step(u)
        assert abs(m.node_quality[plant.net.node_index("5")] - 0.6) < 1e-9


def test_epanet_is_imported_only_by_the_plant_adapter():
    for path in (ROOT / "dwqc_cli").rglob("*.py"):
        tree = ast.parse(path.read_text())
        mods = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods.add(node.module.split(".")[0])
        rel = path.relative_to(ROOT / "dwqc_cli").parts
        if "epanet" in mods:
            assert rel[0] == "plant", path
        if "osqp" in mods:
            assert rel[0] == "solver", path


def test_a_network_epanet_stops_early_is_named_with_the_fix(tmp_path):
    """A network that does not balance under UNBALANCED STOP ends EPANET's hydraulics before
    the run's end: one PlantError naming the time, the file and the fix (not 'the run has
    already reached its duration'), the EPANET warning recorded, nothing printed per step."""
    import warnings as _w

    from dwqc_cli.config import Scenario
    from dwqc_cli.errors import PlantError
    lines = []
    for ln in (ROOT / "inp" / "Net1.inp").read_text().splitlines():
        if ln.strip() and ln.split()[0].lower() in ("trials", "accuracy", "unbalanced"):
            continue
        lines.append(ln)
        if ln.strip().upper() == "[OPTIONS]":
            lines += [" Trials 2", " Accuracy 0.0000000001", " Unbalanced STOP"]
    inp = tmp_path / "stops.inp"
    inp.write_text("\n".join(lines) + "\n")
    net = read_network(inp)
    sc = Scenario.model_validate({
        "name": "stops", "network": str(inp), "time": {"duration": 7200, "control_step": 300},
        "boosters": [{"node": "10", "type": "SETPOINT"}], "monitored": [{"node": "22"}],
        "controller": {"type": "none"}})
    with _w.catch_warnings():
        _w.simplefilter("error")                     # nothing may reach the user as a warning
        with EpanetPlant(sc, net, drive_boosters=True, record_warnings=True) as plant:
            plant.reset()
            with pytest.raises(PlantError, match="UNBALANCED STOP") as err:
                for _ in range(plant.n_steps):
                    plant.step(np.zeros(1))
            assert "stops.inp" in str(err.value) and "UNBALANCED CONTINUE" in err.value.one_line()
            assert plant.warnings and "EPANET warning" in plant.warnings[0]


def test_step_quality_is_the_measured_step_without_the_measurements():
    """Identification experiments advance the plant with step_quality: the same chlorine at
    every node as step(), step after step, under changing booster values."""
    sc = load_scenario(SCENARIOS / "pipe17_break.yaml").scenario
    net = read_network(sc.network)
    rng = np.random.default_rng(0)
    u = rng.uniform(0.1, 0.6, size=(40, len(sc.boosters)))
    with EpanetPlant(sc, net, drive_boosters=True) as a, EpanetPlant(sc, net, drive_boosters=True) as b:
        a.reset(), b.reset()
        for k in range(len(u)):
            np.testing.assert_array_equal(a.step(u[k]).node_quality, b.step_quality(u[k]))
        assert a.t == b.t and a.k == b.k


def _net1_variant(tmp_path, name: str, junction_elev: dict | None = None,
                  options: list[str] | None = None) -> Path:
    """Net1 with some junction elevations changed and [OPTIONS] lines replaced."""
    out, sec = [], None
    drop = {o.split()[0].lower() for o in options or []}
    for ln in (ROOT / "inp" / "Net1.inp").read_text().splitlines():
        s = ln.strip()
        if s.startswith("["):
            sec = s.upper()
        parts = s.split()
        if sec == "[OPTIONS]" and parts and parts[0].lower() in drop:
            continue
        if sec == "[JUNCTIONS]" and parts and parts[0] in (junction_elev or {}):
            parts[1] = str(junction_elev[parts[0]])
            ln = " ".join(parts)
        out.append(ln)
        if s.upper() == "[OPTIONS]":
            out += [" " + o for o in options or []]
    path = tmp_path / name
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.mark.parametrize("case", ["negative_pressure", "unbalanced"])
def test_an_epanet_warning_says_what_it_is_about(tmp_path, case):
    """owa-epanet's warnings read only 'WARNING': the plant names the cause from the state
    EPANET just solved — the junction with negative pressure and its value (junction 32 of
    Net1 raised 1500 ft above its neighbours), or the trial limit the hydraulics hit."""
    import warnings as _w

    from dwqc_cli.config import Scenario
    inp = (_net1_variant(tmp_path, "neg.inp", junction_elev={"32": 1500}) if case == "negative_pressure"
           else _net1_variant(tmp_path, "unb.inp", options=["Trials 2", "Accuracy 0.0000000001",
                                                           "Unbalanced CONTINUE 10"]))
    sc = Scenario.model_validate({
        "name": case, "network": str(inp), "time": {"duration": 1800, "control_step": 300},
        "boosters": [{"node": "10", "type": "SETPOINT"}], "monitored": [{"node": "22"}],
        "controller": {"type": "none"}})
    with _w.catch_warnings():
        _w.simplefilter("error")
        with EpanetPlant(sc, read_network(inp), drive_boosters=True) as plant:
            plant.reset()
            for _ in range(plant.n_steps):
                plant.step(np.zeros(1))
    assert plant.warnings
    first = plant.warnings[0]
    if case == "negative_pressure":
        assert "negative pressure at 1 junction with demand (32;" in first
        low = float(first.split("lowest ")[1].split()[0])
        assert low < -100 and "psi" in first
    else:
        assert "did not balance within 2 trials" in first


def test_a_break_of_a_link_with_simple_controls_keeps_it_shut_then_hands_it_back():
    """Net3's pipe 330 is opened and closed by two simple controls on tank 1's level; a break
    disables them for its span (the pipe stays shut although the controls would open it) and
    enables them again at the repair (the pipe runs as in the fault-free plant afterwards)."""
    from dwqc_cli.config.faults import PipeBreak
    from dwqc_cli.plant import simulate_hydraulics
    net = read_network(ROOT / "inp" / "Net3.inp")
    j = net.link_index("330")
    kw = dict(duration_s=48 * 3600.0, control_step_s=300.0, network=net)
    free = simulate_hydraulics(net.path, [], **kw)
    brk = simulate_hydraulics(net.path, [PipeBreak(id="b", type="pipe_break", link="330",
                                                   start=0.0, end=24 * 3600.0)], **kw)
    first = free.times < 24 * 3600
    assert np.abs(free.flow[first, j]).max() > 1.0           # the controls open it fault-free
    during = brk.times < 24 * 3600
    assert np.all(brk.flow[during, j] == 0.0)
    assert np.abs(brk.flow[~during, j]).max() > 1.0          # the repair hands it back
