"""Honest hydraulics: a network whose demand-driven hydraulics go negative is called out first
by `scenario new`, `validate` and `simulate`, and recorded in kpis.json (``hydraulics``); the
pressure-driven demand model (``hydraulics: {demand_model: PDA}``) is the fix."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from conftest import ROOT

NET1 = ROOT / "inp" / "Net1.inp"
WARNING = "hydraulics not physical"


@pytest.fixture(scope="module")
def negative(tmp_path_factory):
    """Net1 with junction 32's demand raised from 100 to 1500 gpm: the tank and the pump can
    no longer hold its pressure, which goes negative under demand-driven analysis."""
    d = tmp_path_factory.mktemp("negative")
    text = NET1.read_text()
    raised = re.sub(r"^( 32\s+710\s+)100\b", r"\g<1>1500", text, flags=re.M)
    assert raised != text
    (d / "neg.inp").write_text(raised)
    (d / "neg.yaml").write_text(
        "network: neg.inp\ntime: {duration: 6h, control_step: 5 min}\nband: [0.2, 0.4]\n"
        "boosters: [{node: 10, initial: 0.4}]\nmonitored: [11, 21, 31]\n"
        "evaluation: {start: 2h, end: 6h}\ncontroller: {type: constant}\n")
    (d / "pda.yaml").write_text("extends: neg.yaml\nhydraulics: {demand_model: PDA}\n")
    return d


def _dwqc(cwd, *args):
    """The CLI as a user runs it, stdout and stderr in one stream (in the order printed)."""
    r = subprocess.run([sys.executable, "-m", "dwqc_cli", *map(str, args)], cwd=cwd,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300)
    return r.returncode, r.stdout


def _first(out: str) -> None:
    """The warning is there, with the counts and the fix, before any percentage."""
    assert WARNING in out, out
    line = next(ln for ln in out.splitlines() if WARNING in ln)
    assert re.search(r"negative pressure at \d+ of 9 junctions \(down to -\d", line), line
    assert "demand_model: PDA" in line and "correct the .inp" in line
    assert "%" not in out[:out.index(WARNING)], out


def test_pressure_check_counts_and_message(negative):
    from dwqc_cli.config import load_scenario
    from dwqc_cli.hydraulics.physical import scenario_hydraulics
    from dwqc_cli.plant import read_network
    loaded = load_scenario(negative / "neg.yaml")
    net = read_network(loaded.scenario.network)
    c = scenario_hydraulics(loaded.scenario, net)
    assert set(c) == {"physical", "negative_pressure_junctions", "junctions", "min_pressure",
                      "pressure_unit", "steps_negative", "cut_off_junctions", "message"}
    assert c["physical"] is False and c["junctions"] == 9 and c["pressure_unit"] == "psi"
    assert 0 < c["negative_pressure_junctions"] <= 9 and c["steps_negative"] > 0
    assert c["min_pressure"] < -1.0
    assert "." in c["message"] and c["message"].count(". ") == 0     # one sentence
    # the shipped network is physical, and PDA makes the raised one physical
    shipped = load_scenario(ROOT / "scenarios" / "net1.yaml")
    assert scenario_hydraulics(shipped.scenario, read_network(NET1))["physical"] is True
    pda = load_scenario(negative / "pda.yaml")
    assert pda.scenario.hydraulics.demand_model == "PDA"
    fixed = scenario_hydraulics(pda.scenario, net)
    assert fixed["physical"] is True and fixed["min_pressure"] >= 0


def test_validate_says_so_first(negative):
    rc, out = _dwqc(negative, "validate", "neg.yaml", "pda.yaml")
    assert rc == 0, out
    _first(out)
    assert "ok pda.yaml\n" in out             # the PDA variant is physical, no warning
    assert out.count("warning:") == 1


def test_scenario_new_says_so_first(negative):
    rc, out = _dwqc(negative, "scenario", "new", "--inp", "neg.inp", "--boosters", "1",
                    "--monitored", "3", "--duration-h", "6", "--controller", "constant",
                    "--out", "gen.yaml")
    assert rc == 0, out
    _first(out)
    assert out.index(WARNING) < out.index("boosters:")
    # the generated file says it too, among its warnings (the YAML is what the user keeps)
    text = (negative / "gen.yaml").read_text()
    assert "# WARNING: hydraulics not physical: " in text
    assert text.index("# WARNING: hydraulics not physical") < text.index("\nboosters:")


def test_simulate_says_so_first_and_kpis_record_it(negative):
    rc, out = _dwqc(negative, "simulate", "--scenario", "neg.yaml", "--out", "runs/neg",
                    "--no-report")
    assert rc == 0, out
    _first(out)
    k = json.loads((negative / "runs" / "neg" / "kpis.json").read_text())["hydraulics"]
    assert k["physical"] is False and k["negative_pressure_junctions"] > 0
    assert k["steps_negative"] > 0 and k["min_pressure"] < 0 and k["pressure_unit"] == "psi"
    assert isinstance(k["message"], str) and "demand_model: PDA" in k["message"]
    rc, out = _dwqc(negative, "simulate", "--scenario", "pda.yaml", "--out", "runs/pda",
                    "--no-report")
    assert rc == 0 and WARNING not in out, out
    k = json.loads((negative / "runs" / "pda" / "kpis.json").read_text())["hydraulics"]
    assert k["physical"] is True and k["negative_pressure_junctions"] == 0


def test_a_network_that_moves_no_water_is_not_physical():
    """Pressure-driven demands on a network whose heads cannot push water anywhere (the
    hanoi-exeter .inp under PDA: every flow about 1e-10, every pressure about 0) gave
    'physical' and 100 % in band: flows that carry nothing say so."""
    import numpy as np

    from dwqc_cli.hydraulics.physical import pressure_check
    from dwqc_cli.plant import read_network
    net = read_network(ROOT / "inp" / "thesis_benchmark.inp")
    p = np.zeros((5, net.n_nodes))
    still = pressure_check(p, net, "PDA", flow=np.full((5, net.n_links), 1e-10))
    assert still["physical"] is False and still["no_flow"] is True
    assert "moves no water" in still["message"]
    moving = pressure_check(p, net, "PDA", flow=np.full((5, net.n_links), 50.0))
    assert moving["physical"] is True and "no_flow" not in moving


def test_a_diverged_solution_is_named_so():
    """Pressures of -1e35 m are no network short of water: the message says the hydraulic
    solution diverged instead of printing the number as a pressure deficit."""
    import numpy as np

    from dwqc_cli.hydraulics.physical import pressure_check
    from dwqc_cli.plant import read_network
    net = read_network(ROOT / "inp" / "thesis_benchmark.inp")
    p = np.full((3, net.n_nodes), 20.0)
    p[1, 3] = -6.8e35
    out = pressure_check(p, net, "DDA")
    assert out["physical"] is False and "diverged" in out["message"]
    assert "6.8e+35" in out["message"] and "-680469" not in out["message"]
    p[1, 3] = -12.0
    assert "diverged" not in pressure_check(p, net, "DDA")["message"]


def test_nodes_a_fault_cuts_off_are_left_out_while_it_is_on():
    """A break that cuts junctions off from every source leaves EPANET's pressures there
    meaningless (a demand-driven solve diverges on them: -4e6 psi on ky6): those node-steps
    are left out and counted, the rest of the network is judged as before; the mask follows
    the faults' times (the one activity test) and the states' cut-off nodes."""
    from types import SimpleNamespace

    import numpy as np

    from dwqc_cli.hydraulics.physical import fault_cut_off, pressure_check
    from dwqc_cli.plant import read_network
    net = read_network(ROOT / "inp" / "thesis_benchmark.inp")
    times = np.arange(6) * 600.0
    iso = np.zeros((6, net.n_nodes), bool)
    iso[:, 3] = True                               # the break's state: node 3 cut off
    states = [SimpleNamespace(active_faults=(), isolated=np.zeros_like(iso)),
              SimpleNamespace(active_faults=("b",), isolated=iso)]
    b = SimpleNamespace(id="b", start=1200.0, end=3000.0)
    cut = fault_cut_off(times, [b], states, net.n_nodes)
    assert cut[:, 3].tolist() == [False, False, True, True, True, False]
    assert not cut[:, np.arange(net.n_nodes) != 3].any()
    open_ended = fault_cut_off(times, [SimpleNamespace(id="b", start=1200.0, end=None)], states,
                               net.n_nodes)
    assert open_ended[:, 3].tolist() == [False, False, True, True, True, True]
    # two breaks that cut node 4 off only together: while both are on; a node the
    # fault-free state itself cuts off at some hour (5) is never excused
    both = np.zeros_like(iso)
    both[:, 4] = both[:, 5] = True
    normal = np.zeros_like(iso)
    normal[2, 5] = True
    two = [SimpleNamespace(active_faults=(), isolated=normal),
           SimpleNamespace(active_faults=("b", "c"), isolated=both)]
    ev = [SimpleNamespace(id="b", start=600.0, end=3000.0),
          SimpleNamespace(id="c", start=1800.0, end=2400.0)]
    m = fault_cut_off(times, ev, two, net.n_nodes)
    assert m[:, 4].tolist() == [False, False, False, True, False, False]
    assert not m[:, 5].any()
    p = np.full((6, net.n_nodes), 20.0)
    p[2:5, 3] = -4e6                               # only while it is cut off
    bad = pressure_check(p, net, "DDA")
    assert bad["physical"] is False and "diverged" in bad["message"]
    ok = pressure_check(p, net, "DDA", cut_off=cut)
    assert ok["physical"] is True and ok["cut_off_junctions"] == 1
    assert "leaving out the 1 junction a fault cuts off" in ok["message"]
    p[0, 3] = -5.0                                 # negative before the break: still counted
    still = pressure_check(p, net, "DDA", cut_off=cut)
    assert still["physical"] is False and still["negative_pressure_junctions"] == 1
    assert still["min_pressure"] == -5.0


def test_a_run_with_two_breaks_that_cut_a_node_off_together_is_judged_without_it(tmp_path):
    """The thesis benchmark with pipes 19 and 20 broken at once (10-14 h and 11-13 h): node
    11 has no source while both are, and a demand-driven solve diverges there (-2e7 psi):
    kpis.json's hydraulics leave it out while both are on and the run is physical."""
    import yaml as _yaml

    from dwqc_cli import api
    base = _yaml.safe_load((ROOT / "scenarios" / "normal_base.yaml").read_text())
    base["network"] = str(ROOT / "inp" / "thesis_benchmark.inp")
    base["time"]["duration"] = "16h"
    base["faults"] = [{"id": "b19", "type": "pipe_break", "link": 19, "start": "10:00",
                       "end": "14:00"},
                      {"id": "b20", "type": "pipe_break", "link": 20, "start": "11:00",
                       "end": "13:00"}]
    base["controller"] = {"type": "none"}
    base.pop("evaluation", None)
    p = tmp_path / "two.yaml"
    p.write_text(_yaml.safe_dump(base))
    h = api.run(p).kpis["hydraulics"]
    assert h["physical"] is True and h["cut_off_junctions"] == 1, h
