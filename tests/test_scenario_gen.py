"""`dwqc scenario new` on small networks, against EPANET: the chlorine set-up is real and the
band reachable, every decision is commented, the boosters start at the best constant dosing,
and identification experiments run on exactly the scenario's plant, around the band."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from dwqc_cli.config import Scenario
from dwqc_cli.config.units import parse_seconds
from dwqc_cli.plant import read_network
from dwqc_cli.scenario_gen import (best_constant_values, chlorine_setup, constant_run,
                                   has_real_chlorine, new_scenario)

ROOT = Path(__file__).resolve().parent.parent
NET1 = ROOT / "inp" / "Net1.inp"


@pytest.fixture(scope="module")
def net1_gen(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "net1.yaml"
    gen = new_scenario(NET1, 2, 5, out=out)
    out.write_text(gen.yaml_text)
    return gen, out


def test_net1_sources_above_band_are_overridden_with_a_warning(net1_gen):
    gen, out = net1_gen
    net = read_network(NET1)
    # Net1's reservoir 9 and tank 2 start at 1.0 mg/L: above the 0.4 high, out of reach
    assert float(net.initial_quality[net.node_index("9")]) == 1.0
    assert any("exceeds the band's high" in w and "9 1" in w for w in gen.warnings)
    q = gen.scenario.quality
    assert q is not None and q.initial == pytest.approx(0.3)
    assert {s.node: s.value for s in q.sources} == {"9": pytest.approx(0.3)}
    # the plant really runs at the override: with every booster passing, no node exceeds
    # the band's high after the first hours
    sc = gen.scenario
    run = constant_run(sc, net, np.zeros(len(sc.boosters)))
    assert run.y[36:].max() <= sc.band.high + 1e-6


def test_generated_scenario_validates_and_comments_every_decision(net1_gen):
    from dwqc_cli import api
    gen, out = net1_gen
    assert api.validate(out) == []
    text = out.read_text()
    for what in ("Control step", "Chlorine:", "Boosters", "Look-ahead", "Evaluation from",
                 "Mode ", "Booster limits", "best constant dosing", "Monitored:"):
        assert what in text, what
    # plain words: no internal names or symbols in the comments
    comments = "\n".join(x for x in text.splitlines() if x.startswith("#"))
    for jargon in ("high / g", "anchors", "gain g", "pool nodes", "joint LP", "scenario_gen.",
                   "partition.select_boosters", "greedy"):
        assert jargon not in comments, jargon
    data = yaml.safe_load(text)
    c = data["controller"]
    # times in clock units, as a person writes them, and they read back to the model's seconds
    assert data["time"]["control_step"] == "5 min" and c["head_span"] == "30 min"
    assert re.fullmatch(r"\d+h", c["prediction_horizon"]) and re.fullmatch(
        r"\d+:\d\d", data["evaluation"]["start"])
    sc = gen.scenario
    assert parse_seconds(c["prediction_horizon"]) == sc.controller.prediction_horizon
    assert parse_seconds(data["evaluation"]["start"]) == sc.evaluation.start
    assert parse_seconds(data["time"]["duration"]) == sc.time.duration
    # horizon from the measured delays, blocking with a fine head (not the schema defaults)
    assert c["head_blocking"] == 1 and c["move_blocking"] > 1
    assert 3 * 3600 <= sc.controller.prediction_horizon <= 86400
    assert sc.evaluation.start >= 3600.0
    # every booster controls something: its initial value is its best constant
    assert {b["node"]: b["initial"] for b in data["boosters"]} == pytest.approx(
        {b: min(v, next(x["u_max"] for x in data["boosters"] if x["node"] == b))
         for b, v in gen.constant_values.items()})
    held = len(gen.monitored) - len(gen.not_held)
    assert f"Monitored: {held} of {len(gen.monitored)} held" in text


def test_best_constant_beats_passing_and_stays_in_bounds(net1_gen):
    gen, _ = net1_gen
    sc, net = gen.scenario, read_network(NET1)
    bc = best_constant_values(sc, net, iterations=1, scales=())
    free = constant_run(sc, net, np.zeros(len(sc.boosters)))
    assert bc.in_band >= free.in_band
    for b in sc.boosters:
        assert b.u_min - 1e-9 <= bc.values[b.node] <= b.u_max + 1e-9
    # the reported fraction is the EPANET run's at those values
    again = constant_run(sc, net, np.array([bc.values[b] for b in sc.booster_ids]))
    assert again.in_band == pytest.approx(bc.in_band)


def test_best_constant_ties_go_to_the_least_chlorine(net1_gen):
    """Where several candidates hold as many samples in band (a band so wide that every
    dose holds it), the yardstick is the one adding the least chlorine, not the first tried
    (the probe above the inflows); no dosing at all is a candidate."""
    gen, _ = net1_gen
    net = read_network(NET1)
    sc = gen.scenario.model_copy(update={"band": gen.scenario.band.model_copy(
        update={"low": 1e-3, "high": 10.0})})
    bc = best_constant_values(sc, net, iterations=1)
    free = constant_run(sc, net, np.zeros(len(sc.boosters)))
    tied = [u for u, f in bc.tried if f == bc.in_band]
    assert len(tied) >= 2                                  # the question is real
    inflow = bc.inflow_mean_mg_L

    def added(u):
        return sum(max(u[b] - inflow[b], 0.0) for b in u)
    assert added(bc.values) <= min(added(u) for u in tied) + 1e-3
    if free.in_band == bc.in_band:                         # no dosing holds as many
        assert all(v == 0.0 for v in bc.values.values())


def _empty_chlorine_inp(tmp_path: Path) -> Path:
    """Net1 with chlorine declared but empty: zero decay, zero initial quality, no source."""
    text = NET1.read_text()
    text = re.sub(r"\[QUALITY\].*?\n\n", "[QUALITY]\n\n", text, flags=re.S)
    text = re.sub(r" Global Bulk\s+-?[\d.]+", " Global Bulk 0", text)
    text = re.sub(r" Global Wall\s+-?[\d.]+", " Global Wall 0", text)
    p = tmp_path / "empty_cl.inp"
    p.write_text(text)
    return p


def test_declared_but_empty_chlorine_counts_as_none(tmp_path):
    net = read_network(_empty_chlorine_inp(tmp_path))
    assert net.has_chlorine
    real, why = has_real_chlorine(net)
    assert not real and "zero decay" in why
    setup = chlorine_setup(net, (0.2, 0.4))
    assert setup.added and setup.quality["bulk_coeff"] < 0
    assert [s["node"] for s in setup.quality["sources"]] == ["9"]
    real1, _ = has_real_chlorine(read_network(NET1))
    assert real1


def test_identification_uses_the_scenarios_sources_and_stays_in_bounds(net1_gen):
    """The .inp says 1.0 mg/L at reservoir 9; the scenario's plant runs 0.3: the experiment
    design must follow the plant (design levels inside the bounds, low <= high, near the band)."""
    from dwqc_cli.identify.pipeline import Settings, prepare_state
    from dwqc_cli.identify.regime import effective_source_max

    gen, _ = net1_gen
    sc, net = gen.scenario, read_network(NET1)
    assert effective_source_max(sc, net) == pytest.approx(0.3)
    bare = sc.model_copy(update={"quality": None})
    assert effective_source_max(bare, net) == pytest.approx(1.0)
    short = sc.model_copy(update={"time": sc.time.model_copy(update={"duration": 6 * 3600.0})})
    prep = prepare_state(short, net, "normal", [], Settings(n_experiments=2, horizon_s=3600.0))
    d = prep.design
    umin = np.array([b.u_min for b in sc.boosters])
    umax = np.array([b.u_max for b in sc.boosters])
    assert np.all(d.lo >= umin - 1e-9) and np.all(d.hi <= umax + 1e-9) and np.all(d.lo <= d.hi)
    # around the operating regime: the low level sits near the plant's 0.3 mg/L inflow, not
    # the .inp's 1.0
    assert d.lo.min() < 0.5 and d.center is not None
    for u in prep.inputs:
        assert u.min() >= 0.0 and u.max() <= umax.max() + 1e-9


def test_ladder_levels_never_put_low_above_high():
    """Sources above the bounds (the impossible band) used to give a low level above u_max."""
    from dwqc_cli.identify.experiments import ladder_levels

    sc = Scenario.model_validate({
        "network": str(NET1), "band": {"low": 0.2, "high": 0.4},
        "boosters": [{"node": "10", "u_max": 0.2}, {"node": "12", "u_max": 1.0}],
        "monitored": ["21"]})
    empty = tuple(np.zeros(0, int) for _ in range(4)) + (np.zeros(0),)
    lo, hi, _ = ladder_levels(sc, empty, 10, 1.2, amplitude=0.15, margin=0.03)
    assert np.all(lo <= hi) and np.all(hi <= np.array([0.2, 1.0]) + 1e-12)


def test_partition_json_is_strict(tmp_path, net1_gen):
    from dwqc_cli import api
    from dwqc_cli.cli.partition import strict_partition_json

    _gen, out = net1_gen
    data = strict_partition_json(api.partition(out).to_json())

    def refuse(c):
        raise ValueError(f"non-strict JSON constant {c}")

    back = json.loads(json.dumps(data, allow_nan=False), parse_constant=refuse)
    for st in back["states"]:
        for b, info in st["boosters"].items():
            for n in info["controls"]:
                assert n in info["delay_min"] and n in info["impact"]
                if info["delay_min"][n] is None:
                    assert n in info["missing"]
    # the strict form replaces non-finite values and says where
    raw = {"states": [{"name": "s", "boosters": {"b": {"controls": ["n"], "delay_min": {
        "n": [float("-inf"), 3.0]}, "impact": {}}}}]}
    fixed = strict_partition_json(raw)
    assert fixed["states"][0]["boosters"]["b"]["delay_min"]["n"] == [None, 3.0]
    assert fixed["states"][0]["boosters"]["b"]["missing"]["n"]
    assert fixed["states"][0]["nulls"]


def test_mode_plans_together_boosters_whose_water_meets(net1_gen):
    """Boosters whose water both reach one held node (mean gain >= COUPLE_MIN_GAIN each, the
    gains computed additively so a SETPOINT booster's inflow counts) are one region: the
    generated mode is decentralized only when no held node couples two regions."""
    from dwqc_cli.partition.zones import zones_and_regions
    from dwqc_cli.scenario_gen.generator import COUPLE_MIN_GAIN, _pair_stats_gain_only
    gen, _ = net1_gen
    sc = gen.scenario
    net = read_network(NET1)
    held = [n for n in sc.monitored_ids if n not in gen.not_held]
    mean, _, _ = _pair_stats_gain_only(sc, net, sc.booster_ids, held)
    coupled = {b: [n for j, n in enumerate(held) if mean[i, j] >= COUPLE_MIN_GAIN]
               for i, b in enumerate(sc.booster_ids)}
    _, regions = zones_and_regions(coupled)
    shared = any(sum(mean[:, j] >= COUPLE_MIN_GAIN) > 1 for j in range(len(held)))
    assert sc.controller.mode == ("centralized" if shared or len(regions) <= 1
                                  else "decentralized")
    assert "planned together" in gen.yaml_text or "solve apart" in gen.yaml_text


def test_flowpaced_boosters_get_doses_that_beat_no_dosing(tmp_path):
    """--booster-type FLOWPACED: the boosters are written FLOWPACED, their initial values are
    doses (the best constant dosing on EPANET beats dosing nothing), and the scenario says so."""
    out = tmp_path / "fp.yaml"
    gen = new_scenario(NET1, 2, 5, out=out, booster_type="FLOWPACED")
    sc = gen.scenario
    assert {b.type for b in sc.boosters} == {"FLOWPACED"}
    assert "Boosters FLOWPACED" in gen.yaml_text
    net = read_network(NET1)
    u = np.array([b.initial for b in sc.boosters])
    assert (u >= 0).all() and (u <= [b.u_max for b in sc.boosters]).all()
    dosed = constant_run(sc, net, u)
    passing = constant_run(sc, net, np.zeros(len(u)))
    assert dosed.in_band > passing.in_band
    with pytest.raises(Exception, match="SETPOINT or FLOWPACED"):
        new_scenario(NET1, 2, 5, out=out, booster_type="MASS")
    # its identification writes strict JSON (no SETPOINT booster: none inactive, not NaN)
    import json
    from dwqc_cli import api
    out.write_text(gen.yaml_text)
    res = api.identify(out, tmp_path / "id", plots=False)
    fit = json.loads((res.directory / "fit.json").read_text(),
                     parse_constant=lambda c: pytest.fail(f"fit.json holds {c}"))
    assert fit["states"]["normal"]["boosters_inactive_fraction_validation"] == 0.0


def test_no_set_point_above_what_its_nearest_held_node_can_take(tmp_path):
    """A SETPOINT booster's u_max is at most high / g (g: its largest mean gain to a held node),
    unless its best constant is already higher: above that the node is over the band (Net3:
    booster 208 feeds node 209 at gain ~0.99)."""
    from dwqc_cli.scenario_gen.generator import _pair_stats_gain_only
    inp = ROOT / "inp" / "Net3.inp"
    gen = new_scenario(inp, 4, 10, out=tmp_path / "net3.yaml")
    sc = gen.scenario
    net = read_network(inp)
    held = [n for n in sc.monitored_ids if n not in gen.not_held]
    mean, _, _ = _pair_stats_gain_only(sc, net, sc.booster_ids, held)
    high = sc.band.high
    best = mean.argmax(axis=0)
    for i, b in enumerate(sc.boosters):
        g = float(mean[i][best == i].max(initial=0.0))      # the nodes it holds
        if g > 0:
            assert b.u_max <= max(b.initial, high / g + 0.01) + 1e-9, (b.node, b.u_max, g)
    assert "puts its most strongly fed monitored node at the band's high" in gen.yaml_text


def test_no_room_above_a_constant_that_puts_its_node_in_the_safety_zone():
    """Where the best constant already puts the booster's most strongly fed node inside the
    controller's safety zone (Extended_Hanoi: 0.3975 mg/L at gain ~0.99 against a band's high
    of 0.4), u_max is that constant; with room below the zone the high / g cap of before; a
    FLOWPACED dose is not capped at its constant."""
    from dwqc_cli.scenario_gen.generator import near_node_cap
    assert near_node_cap(0.55, 0.3975, 0.988, 0.4, 0.37) == 0.3975
    assert near_node_cap(0.55, 0.30, 0.988, 0.4, 0.37) == pytest.approx(0.405)
    assert near_node_cap(0.55, 0.30, 0.5, 0.4, 0.37) == 0.55          # the cap does not bind
    assert near_node_cap(0.55, 0.3975, 0.988, 0.4, 0.37, "FLOWPACED") == pytest.approx(0.405)
    assert near_node_cap(0.55, 0.45, 0.95, 0.4, 0.37) == 0.45         # never below the constant


def test_scenario_new_takes_the_users_band_and_refuses_an_empty_one(tmp_path):
    """--band LOW HIGH: the scenario's band is the user's, the comments say what follows from
    it; LOW >= HIGH is a one-line error before any work."""
    import yaml as _yaml
    from dwqc_cli import api as _api
    from dwqc_cli.errors import ScenarioError as _SE
    out = tmp_path / "b.yaml"
    gen = _api.scenario_new(ROOT / "inp" / "Net1.inp", 2, 5, out, band=(0.25, 0.45))
    data = _yaml.safe_load(out.read_text())
    assert data["band"] == {"low": 0.25, "high": 0.45}
    assert "# - Band 0.25-0.45 mg/L (--band" in gen.yaml_text
    with pytest.raises(_SE, match="LOW must be above 0 and below HIGH"):
        _api.scenario_new(ROOT / "inp" / "Net1.inp", 2, 5, tmp_path / "c.yaml", band=(0.4, 0.2))
    assert not (tmp_path / "c.yaml").exists()


def test_generated_scenario_is_ready_for_a_pipe_break(tmp_path):
    """The generated YAML carries a commented 4 h break of a pipe next to a booster (or a
    critical pipe) inside the evaluation window and residual fault detection: uncommented, it
    validates and the pipe is one of the network's."""
    import yaml

    from dwqc_cli import api
    from dwqc_cli.scenario_gen import new_scenario
    out = tmp_path / "gen.yaml"
    gen = new_scenario(NET1, 2, 5, out=out, baseline=False)
    assert gen.scenario.controller.fault_detection.mode == "residual"
    lines = gen.yaml_text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("# faults:"))
    fault = yaml.safe_load(lines[i + 1].lstrip("# ").lstrip("- "))
    assert fault["type"] == "pipe_break"
    data = yaml.safe_load(gen.yaml_text)
    data["faults"] = [fault]
    out.write_text(yaml.safe_dump(data))
    assert api.validate(out) == []
    sc = api.load(out).scenario
    f = sc.faults[0]
    assert sc.evaluation.start <= f.start < f.end <= sc.evaluation.end
    assert f.end - f.start == 4 * 3600.0


@given(w0=st.integers(0, 40 * 3600).map(float), span=st.integers(1800, 48 * 3600).map(float))
@settings(deadline=None)
def test_the_template_break_ends_inside_the_window_with_time_after_it(w0, span):
    """(Windows in whole seconds, as control steps are.) The commented break lasts 4 h (at
    most half the window), starts inside the window and
    is repaired at least an hour (a quarter of a short window) before the window ends, so
    uncommented the run sees the repair too (Richmond's 6 h window: it ended at the end)."""
    from dwqc_cli.scenario_gen.faults import BREAK_S, break_times
    w1 = w0 + span
    s, e = break_times((w0, w1))
    assert w0 <= s < e
    assert e - s == pytest.approx(min(BREAK_S, span / 2))
    assert e <= w1 - min(3600.0, span / 4) + 60.0      # (the start on a whole minute)
    from dwqc_cli.config.units import clock_hm
    assert w0 <= parse_seconds(clock_hm(s)) == s         # written as it is, inside the window


def test_the_template_break_is_one_epanet_runs_with_water_in_it(tmp_path):
    """On Net3 the commented break closes a pipe that carries water over the break's hours in
    the fault-free run (else nothing changes and no detector can see it: Net2's pipe 1), and
    EPANET runs the network with it closed from the start, as its state's model is identified,
    without negative pressures outside the nodes it cuts off."""
    from dwqc_cli.config.checks import resolved_duration
    from dwqc_cli.config.faults import PipeBreak
    from dwqc_cli.hydraulics import operational_states
    from dwqc_cli.hydraulics.physical import pressure_check
    from dwqc_cli.hydraulics.states import state_hydraulics
    from dwqc_cli.scenario_gen import new_scenario
    gen = new_scenario(ROOT / "inp" / "Net3.inp", 3, 6, out=tmp_path / "n3.yaml", baseline=False)
    lines = gen.yaml_text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("# faults:"))
    fault = yaml.safe_load(lines[i + 1].lstrip("# ").lstrip("- "))
    sc, net = gen.scenario, read_network(ROOT / "inp" / "Net3.inp")
    normal = operational_states(sc, net)[0].record
    j = net.link_index(str(fault["link"]))
    f0, f1 = parse_seconds(fault["start"]), parse_seconds(fault["end"])
    q = [abs(normal.flow[normal.at(t), j]) for t in np.arange(f0, f1, 300.0)]
    assert max(q) > 0.05 * np.abs(normal.flow[:, j]).mean()
    st_ = state_hydraulics(net, [PipeBreak(id="x", type="pipe_break", link=str(fault["link"]),
                                           start=0.0)],
                           duration_s=resolved_duration(sc, net),
                           control_step_s=float(sc.time.control_step), scenario=sc)
    assert st_.record is not None and st_.record.times[-1] >= normal.times[-1] - 300.0
    base = pressure_check(normal.pressure, net, "DDA")
    got = pressure_check(st_.record.pressure, net, "DDA", cut_off=st_.isolated)
    assert got["negative_pressure_junctions"] <= base["negative_pressure_junctions"]


def test_no_break_to_uncomment_where_epanet_cannot_run_any(tmp_path, monkeypatch):
    """Where EPANET stops with every candidate pipe closed (Richmond's .inp says UNBALANCED
    STOP), the YAML says so and why instead of a break that would stop the run."""
    import dwqc_cli.hydraulics.states as hs
    from dwqc_cli.scenario_gen import new_scenario
    real = hs.state_hydraulics

    def stops(network, faults, **kw):
        st_ = real(network, faults, **kw)
        return (dataclasses.replace(st_, record=None, error="EPANET stopped")
                if any(f.type == "pipe_break" for f in faults) else st_)
    monkeypatch.setattr(hs, "state_hydraulics", stops)
    gen = new_scenario(NET1, 2, 5, out=tmp_path / "r.yaml", baseline=False)
    assert not any(ln.startswith("# faults:") for ln in gen.yaml_text.splitlines())
    note = next(ln for ln in gen.yaml_text.splitlines() if "Fault tolerance" in ln)
    assert "no pipe break to uncomment" in note and "EPANET stopped" in note


def test_the_template_break_is_a_pipe_even_where_a_pump_is_the_bridge(tmp_path):
    """A pump can be a critical link (here the only way from the reservoir to a loop); the
    template's pipe_break must name a pipe, or uncommented it fails validation."""
    from dwqc_cli import api
    inp = ROOT / "tests" / "data" / "pump_bridge.inp"
    gen = new_scenario(inp, 1, 2, out=tmp_path / "p.yaml", baseline=False)
    lines = gen.yaml_text.splitlines()
    i = next((k for k, ln in enumerate(lines) if ln.startswith("# faults:")), None)
    if i is None:                       # no usable pipe: said so, nothing to uncomment
        assert any("Fault tolerance" in ln for ln in lines)
        return
    fault = yaml.safe_load(lines[i + 1].lstrip("# ").lstrip("- "))
    net = read_network(inp)
    assert net.link_types[net.link_index(str(fault["link"]))] == "pipe"
    data = yaml.safe_load(gen.yaml_text)
    data["faults"] = [fault]
    data["network"] = str(inp)
    out = tmp_path / "q.yaml"
    out.write_text(yaml.safe_dump(data))
    assert api.validate(out) == []


def test_a_kept_chemical_that_does_not_decay_is_warned_about(tmp_path):
    """A .inp chemical kept as the scenario's chlorine: no warning for the benchmark's
    decaying 'Chlorine'; with every decay coefficient 0 it is a conservative substance, and
    the generator says so."""
    inp = ROOT / "inp" / "thesis_benchmark.inp"
    assert chlorine_setup(read_network(inp), (0.2, 0.4)).warnings == []
    text = inp.read_text().replace("Global Bulk -0.5", "Global Bulk 0").replace(
        "Global Wall -1", "Global Wall 0")
    flat = tmp_path / "no_decay.inp"
    flat.write_text(text)
    w = chlorine_setup(read_network(flat), (0.2, 0.4)).warnings
    assert any("does not decay" in x for x in w), w
