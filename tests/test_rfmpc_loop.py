"""RFMPC in closed loop against EPANET on the benchmark (short horizon and run, so that the
identification and the loop take seconds): band held, solver block, feasibility record,
controller warnings, and an impossible request that runs to the end with a warning."""

import json
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dwqc_cli import api
from dwqc_cli.config.models import Booster
from dwqc_cli import pipeline
from dwqc_cli.control import build_controller
from dwqc_cli.simulate.loop import run_closed_loop
from dwqc_cli.results.kpis import compute_kpis

ROOT = Path(__file__).resolve().parents[1]
SHORT = """
extends: {normal}
time: {{duration: 3h, control_step: 5 min}}
evaluation: {{start: 1h, end: 3h}}
controller:
  type: rfmpc
  mode: {mode}
  prediction_horizon: 2h
  control_horizon: 2h
  move_blocking: 6
  feasibility_every: 1h
  feasibility_horizon: 1h
"""


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("rfmpc_loop")
    f = d / "short.yaml"
    f.write_text(textwrap.dedent(SHORT.format(normal=ROOT / "scenarios" / "normal.yaml",
                                              mode="decentralized")))
    res = api.simulate(f, d / "run", report=False)
    return f, res


def test_decentralized_rfmpc_holds_the_band_against_epanet(short_run):
    _, res = short_run
    k = res.kpis
    assert k["controller"] == "rfmpc"
    # the largest injection step over the evaluation window leaves out the start-up
    u = res.record.injection
    t = res.record.times
    du = np.abs(np.diff(u, axis=0))
    in_win = t[1:] >= 3600.0 - 1e-9
    assert k["max_injection_step_in_window_mg_L"] == pytest.approx(du[in_win].max())
    assert k["max_injection_step_mg_L"] == pytest.approx(du.max())
    assert k["in_band_fraction_overall"] >= 0.97
    s = k["solver"]
    for key in ("steps", "median_ms", "p95_ms", "max_ms", "mean_iterations", "infeasible_steps"):
        assert key in s
    assert s["steps"] == 36 * len(s["agents"])
    assert s["solver_status"].get("solved", 0) + s["solver_status"].get("solved_inaccurate", 0) == s["steps"]
    rec = pd.read_parquet(res.run_dir / "feasibility_record.parquet")
    assert {"robustly_feasible", "infeasible_nodes", "max_slack_mg_L", "in_robust_box"} <= set(rec.columns)
    doc = json.loads((res.run_dir / "feasibility.json").read_text())
    assert doc["infeasible_steps"] == s["infeasible_steps"]
    # slack somewhere in the 24 h plan vs slack within its first hour (what bites now)
    assert 0 <= s["infeasible_steps_next_hour"] <= s["infeasible_steps"]
    # infeasibility within the plan's first hour at a noticeable share of steps is a warning
    # the CLI prints (slack only far ahead is the horizon's uncertainty: counted, not warned)
    man = json.loads((res.run_dir / "manifest.json").read_text())
    warned = any("not robustly feasible" in w for w in res.warnings)
    assert warned == (s["infeasible_steps_next_hour"] >= max(3, 0.02 * 36))
    assert man["controller_warnings"] == list(res.warnings)


def test_impossible_band_runs_to_the_end_and_reports(short_run):
    f, _ = short_run
    loaded, net = api.load_checked(f)
    models = api.models_for(loaded, net)
    sc = loaded.scenario
    capped = [Booster(**{**b.model_dump(), "u_max": 0.05, "initial": 0.05}) for b in sc.boosters]
    sc = sc.model_copy(update={"boosters": capped})
    ctrl = build_controller(sc, net, pipeline.controller_inputs(loaded, net, models=models))
    rec = run_closed_loop(sc, net, ctrl)
    assert rec.times[-1] == pytest.approx(3 * 3600.0)
    assert np.nanmax(rec.injection) <= 0.05 + 1e-9                 # bounds never dropped
    k = compute_kpis(rec)
    assert k["in_band_fraction_overall"] < 0.5
    st = ctrl.stats
    assert st["infeasible_steps"] >= 30 and len(st["infeasible_nodes"]) >= 8
    assert st["infeasible_steps_next_hour"] >= 30      # out of reach now, not only far ahead
    assert any("not robustly feasible" in w for w in st["warnings"])


@pytest.mark.parametrize("prices", [False, True])
def test_distributed_sweeps_upstream_first_and_never_beat_the_centralised_optimum(short_run, prices):
    # the benchmark's zones share no node; 2+5+20 feeds the inflow of SETPOINT boosters 10 and
    # 14, so it is swept first. The centralised comparator is solved to 1e-6 and the cost is
    # its own objective: no distributed plan may be cheaper (beyond the comparator's tolerance)
    f, _ = short_run
    loaded, net = api.load_checked(f)
    models = api.models_for(loaded, net)
    sc = loaded.scenario
    c = sc.controller.model_copy(update={"mode": "distributed", "cooperation": sc.controller.cooperation.model_copy(
        update={"compare_centralized": True, "prices": prices})})
    sc = sc.model_copy(update={"controller": c})
    ctrl = build_controller(sc, net, pipeline.controller_inputs(loaded, net, models=models))
    run_closed_loop(sc, net, ctrl)
    normal = next(s for k, s in ctrl.sets.items() if not k)
    ups = {a: sorted(u) for a, u in normal.upstream.items()}
    down = [a for a in ups if set(a.split("+")) & {"10", "14"}]
    assert len(down) == 2 and all(ups[a] == ["2+5+20"] for a in down)
    rows = [r for r in ctrl.coop_rows if r.get("cost_centralized", 0) > 0]
    assert len(rows) >= 30
    ratio = np.array([r["cost"] / r["cost_centralized"] for r in rows])
    assert ratio.min() >= 1.0 - 1e-3
    assert np.mean([r["converged"] for r in rows]) >= 0.9
    if not prices:   # each agent saw the final plans it reads after one sweep
        assert np.median([r["iterations"] for r in rows]) == 1


def test_coupled_inputs_reach_the_centralised_cost_in_one_sweep(short_run):
    # Stewart et al.'s augmentation for coupled input constraints: 2+5+20 also plans the
    # SETPOINT boosters 10 and 14 whose inflow it feeds (their nodes and active rows), applies
    # only its own; the downstream agents' best responses then agree with it. Solved to 1e-6,
    # the distributed plan costs what the centralised one does, after one sweep.
    f, _ = short_run
    loaded, net = api.load_checked(f)
    models = api.models_for(loaded, net)
    sc = loaded.scenario

    def run(coupled: bool):
        c = sc.controller.model_copy(update={
            "mode": "distributed", "solver_tolerance": 1e-6,
            "cooperation": sc.controller.cooperation.model_copy(
                update={"compare_centralized": True, "coupled_inputs": coupled, "tolerance": 1e-3})})
        s = sc.model_copy(update={"controller": c})
        ctrl = build_controller(s, net, pipeline.controller_inputs(replace(loaded, scenario=s), net,
                                                                   models=models))
        run_closed_loop(s, net, ctrl)
        rows = [r for r in ctrl.coop_rows if r.get("cost_centralized", 0) > 0]
        return ctrl, np.array([r["cost"] / r["cost_centralized"] for r in rows]), rows

    ctrl, ratio, rows = run(True)
    normal = next(s for k, s in ctrl.sets.items() if not k)
    aug, own, owners = normal.coupled["2+5+20"]
    assert set(aug.zone.boosters) == {"2", "5", "20", "10", "14"} and list(own) == [0, 1, 2]
    assert {"9", "11", "12", "15", "16"} <= set(aug.zone.nodes) and set(owners) == {"10", "14"}
    assert len(ratio) >= 30 and ratio.min() >= 1.0 - 1e-3
    # (the 2 h horizon's costs fall to ~0.02 late in the run, where 1 % is solver noise)
    assert np.mean(ratio <= 1.01) >= 0.9 and np.median(ratio) <= 1.001
    assert np.median([r["iterations"] for r in rows]) == 1
    # without the augmentation the upstream agent ignores what its inflow costs downstream
    _, plain, _ = run(False)
    assert np.median(plain) > np.median(ratio)


def test_feasibility_boxes_are_cached_as_verified_data(short_run):
    """The offline boxes are kept as a verified entry (JSON + npz, no pickle): an unchanged
    set-up loads them; a corrupt entry is discarded with a notice and recomputed."""
    from dwqc_cli.io.cache import CacheNotice
    f, _ = short_run
    loaded, net = api.load_checked(f)

    def boxes():
        ctrl = build_controller(loaded.scenario, net, pipeline.controller_inputs(loaded, net))
        return ctrl.feasibility
    import shutil
    shutil.rmtree(f.parent / ".dwqc-cache" / "feasibility", ignore_errors=True)
    first = boxes()
    entries = [p for p in (f.parent / ".dwqc-cache" / "feasibility").iterdir()
               if not p.name.startswith(".")]
    assert len(entries) == 1 and (entries[0] / "boxes.npz").is_file()
    assert not list(entries[0].glob("*.pkl"))
    again = boxes()
    for st, agents in first.boxes.items():
        for ag, b in agents.items():
            np.testing.assert_array_equal(b["robust"], again.boxes[st][ag]["robust"])
    (entries[0] / "boxes.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.warns(CacheNotice):
        rebuilt = boxes()
    for st, agents in first.boxes.items():
        for ag, b in agents.items():
            np.testing.assert_allclose(b["robust"], rebuilt.boxes[st][ag]["robust"], equal_nan=True)


def test_unserved_nodes_are_named_with_their_reason(short_run):
    """The benchmark's nodes are all servable; capped boosters make the band unattainable (with
    the numbers), a node no booster controls is unreachable, one reached only after the
    horizon is past it."""
    from dwqc_cli.planning.service import unserved_nodes
    f, _ = short_run
    loaded, net = api.load_checked(f)
    inputs = pipeline.controller_inputs(loaded, net)
    sc, model, controls = loaded.scenario, inputs.models["normal"], inputs.normal.controls
    assert unserved_nodes(sc, model, controls, 24) == []
    capped = sc.model_copy(update={"boosters": [
        Booster(**{**b.model_dump(), "u_max": 0.05, "initial": 0.05}) for b in sc.boosters]})
    got = {u["node"]: u for u in unserved_nodes(capped, model, controls, 24)}
    assert len(got) >= 8
    assert all(u["reason"] == "band unattainable within bounds" and u["side"] == "below"
               and u["best_mg_L"] < 0.25 for u in got.values())
    orphan = {b: [n for n in v if n != "9"] for b, v in controls.items()}
    assert {"node": "9", "reason": "unreachable"}.items() <= \
        next(u for u in unserved_nodes(sc, model, orphan, 24) if u["node"] == "9").items()
    # a node the partition found cut off from every source says so, not just 'no booster'
    from dwqc_cli.planning.service import serviceability
    cut = next(u for u in serviceability(sc, model, orphan, 24, joint_check=False,
                                         disconnected=("9",)).records if u["node"] == "9")
    assert cut["reason"] == "unreachable" and "cut off from every reservoir and tank" in cut["detail"]
    far = unserved_nodes(sc, model, controls, 0)            # a zero-step horizon sees nothing
    assert {u["reason"] for u in far} == {"delay past horizon"}


def test_centralized_qp_carries_only_boosters_that_act_on_its_nodes(short_run):
    f, _ = short_run
    loaded, net = api.load_checked(f)
    c = loaded.scenario.controller.model_copy(update={"mode": "centralized",
                                                     "feasibility_every": 0})
    sc = loaded.scenario.model_copy(update={"controller": c})
    ctrl = build_controller(sc, net, pipeline.controller_inputs(replace(loaded, scenario=sc), net))
    (zone,) = [a.zone for a in ctrl.agents]
    # the benchmark's 8, 25 and 24 control no monitored node and reach none: they hold
    assert {"8", "25", "24"}.isdisjoint(zone.boosters)
    assert {"2", "5", "10", "14", "20"} <= set(zone.boosters)


def test_in_band_is_also_judged_where_the_band_is_within_reach(short_run):
    """A node whose band is out of the boosters' reach for some hours is named with those
    hours, and kpis judge the run on the node-steps within reach too."""
    from dwqc_cli.planning.service import serviceability
    from dwqc_cli.results.kpis import in_band_where_attainable
    f, res = short_run
    loaded, net = api.load_checked(f)
    inputs = pipeline.controller_inputs(loaded, net)
    sc, model, controls = loaded.scenario, inputs.models["normal"], inputs.normal.controls
    full = serviceability(sc, model, controls, 24)
    assert full.attainable.shape == (model.n_steps, len(sc.monitored_ids))
    assert full.attainable[12:].all()    # the benchmark: every node at every step of the window
    k = res.kpis
    assert k["in_band_fraction_where_attainable"] == pytest.approx(k["in_band_fraction_overall"])
    assert k["attainable_fraction"] == 1.0
    # node 9 out of reach for the second hour: boosters capped to nothing then is not
    # expressible as bounds, so cut its gain in the model for those steps instead
    t = model.terms
    i9 = model.nodes.index("9")
    cut = (t.row == i9) & (t.k >= 12) & (t.k < 24)
    from dataclasses import replace as dc_replace
    from dwqc_cli.identify.model import Terms
    terms = Terms(t.k, t.row, t.b, t.d, np.where(cut, 0.0, t.nominal), t.lo, t.hi)
    free = model.free.copy()
    free[12:24, i9] = 0.1                               # its own chlorine below the band then
    cut_model = dc_replace(model, terms=terms, free=free)
    part = serviceability(sc, cut_model, controls, 24)
    rec = next(r for r in part.records if r["node"] == "9")
    assert rec["reason"] == "band unattainable part of the time" and rec["side"] == "below"
    assert rec["hours"][0] == pytest.approx([1.0, 2.0], abs=0.1)
    att = in_band_where_attainable(res.record, part.attainable)
    assert att["attainable_fraction"] < 1.0
    assert att["in_band_fraction_where_attainable_per_node"]["9"] is not None
    # the claim is the cut model's, not the plant's: the real run held node 9 in band in
    # those hours, so checked against EPANET runs the record goes and the steps count
    from dwqc_cli.planning.service import confirmed_by_runs
    from dwqc_cli.results.kpis import in_band_by_step
    held = in_band_by_step(res.record, part.attainable.shape[0])
    assert held[12:24, sc.monitored_ids.index("9")].all()
    checked = confirmed_by_runs(sc, part, held, float(sc.time.control_step))
    assert not [r for r in checked.records if r["node"] == "9"]
    assert in_band_where_attainable(res.record, checked.attainable)["attainable_fraction"] == 1.0
    # a run that held nothing leaves the claim as it was
    same = confirmed_by_runs(sc, part, np.zeros_like(held), float(sc.time.control_step))
    assert [r["reason"] for r in same.records if r["node"] == "9"] == [rec["reason"]]


def test_nodes_that_cannot_be_held_together_are_named(short_run):
    """Two nodes each within the boosters' reach, but never both: the joint check (best
    schedule on the model, the future known) names them with the nodes they compete with,
    and the attainable mask leaves those node-steps out."""
    from dataclasses import replace as dc_replace

    from dwqc_cli.config.models import Band
    from dwqc_cli.planning.service import serviceability
    from dwqc_cli.identify.model import Terms
    f, _ = short_run
    loaded, net = api.load_checked(f)
    inputs = pipeline.controller_inputs(loaded, net)
    sc, model, controls = loaded.scenario, inputs.models["normal"], inputs.normal.controls
    base = serviceability(sc, model, controls, 24)
    assert base.joint is not None and base.joint.solved
    assert not [r for r in base.records if "jointly" in r["reason"]]    # the benchmark: none
    assert (base.attainable <= base.joint.ok).all()          # the mask includes the joint check
    # A and B share a booster; B becomes A's twin in the model, with a band A cannot share
    a, b = next((v[0], v[1]) for v in controls.values() if len(v) >= 2)
    ia, ib = model.nodes.index(a), model.nodes.index(b)
    t = model.terms
    keep = t.row != ib
    twin = t.row == ia
    cat = lambda x, y: np.concatenate([x[keep], y[twin]])        # noqa: E731
    terms = Terms(cat(t.k, t.k), cat(t.row, np.full(t.row.size, ib)), cat(t.b, t.b),
                  cat(t.d, t.d), cat(t.nominal, t.nominal), cat(t.lo, t.lo), cat(t.hi, t.hi))
    free = model.free.copy()
    free[:, ib] = free[:, ia]
    twin_model = dc_replace(model, terms=terms, free=free)
    bands = {a: Band(low=0.25, high=0.28), b: Band(low=0.32, high=0.35)}
    sc2 = sc.model_copy(update={"monitored": [
        m.model_copy(update={"band": bands[m.node]}) if m.node in bands else m
        for m in sc.monitored]})
    got = serviceability(sc2, twin_model, controls, 24)
    alone = [r for r in got.records if r["node"] in (a, b) and "jointly" not in r["reason"]]
    assert not alone                                          # each is within reach on its own
    joint = {r["node"]: r for r in got.records if "jointly" in r["reason"]}
    assert set(joint) & {a, b}
    rec = next(iter(r for n, r in joint.items() if n in (a, b)))
    other = b if rec["node"] == a else a
    assert other in rec["shares_boosters_with"] and rec["hours"]
    ja, jb = sc2.monitored_ids.index(a), sc2.monitored_ids.index(b)
    both = got.attainable[:, ja] & got.attainable[:, jb]
    K = int(round(sc2.time.duration / sc2.time.control_step))
    assert not both[12:K + 1].any()                           # never both, within the window


_CHILD_CHECK = """
import sys
from pathlib import Path
from dwqc_cli import pipeline
from dwqc_cli.control import states_from_partition
from dwqc_cli.partition import partition

import shutil
import threading
stop = threading.Event()
# the CLI's progress display refreshes from a daemon thread of this name: the fork still happens
threading.Thread(target=stop.wait, name=pipeline.PROGRESS_THREAD, daemon=True).start()
tmp = Path(sys.argv[1])
loaded, net = pipeline.load_checked(tmp / "a" / "short.yaml")
child = pipeline._partition_beside(loaded, net)
assert child is not None                                   # nothing cached yet: it starts
child.join()
assert child.exitcode == 0
assert list((tmp / "a" / ".dwqc-cache" / "partition").iterdir())
assert pipeline._partition_beside(loaded, net) is None     # cached now: nothing to gain
# the whole stage on cold caches elsewhere: identification here, partition beside it
loaded, net = pipeline.load_checked(tmp / "b" / "short.yaml")
stages = {}
inputs = pipeline.controller_inputs(loaded, net, stages=stages)
assert set(inputs.models) == {"normal"} and {"identification_s", "partition_s"} <= set(stages)
assert list((tmp / "b" / ".dwqc-cache" / "partition").iterdir())
direct = states_from_partition(partition(loaded, net))
assert [(s.name, s.controls, s.zone_state) for s in inputs.states] == \\
    [(s.name, s.controls, s.zone_state) for s in direct]
# any other thread (a Dask worker's) rules the fork out
threading.Thread(target=stop.wait, name="worker", daemon=True).start()
shutil.rmtree(tmp / "a" / ".dwqc-cache")
assert pipeline._partition_beside(loaded, net) is None
stop.set()
print("ok")
"""


def test_cold_caches_partition_in_a_child_while_identifying(tmp_path):
    """On cold caches the partition is computed (and cached) by a child process while the
    models are identified; the states the controller gets are the partition's own. Run in a
    fresh interpreter: the child is only forked from a process whose only other thread is the
    CLI's progress display, and earlier tests leave threads behind; here (with threads)
    nothing is forked."""
    import shutil
    import subprocess
    import sys
    import threading

    root = Path(__file__).resolve().parent.parent
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "short.yaml").write_text(
            f"extends: {root / 'scenarios' / 'normal.yaml'}\n"
            "time: {duration: 3h, control_step: 5 min}\nevaluation: {start: 1h, end: 3h}\n"
            "controller: {type: rfmpc, prediction_horizon: 1h}\n"
            "identification: {n_experiments: 4}\n")
    out = subprocess.run([sys.executable, "-c", _CHILD_CHECK, str(tmp_path)], cwd=root,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
    if threading.active_count() > 1:
        loaded, net = pipeline.load_checked(tmp_path / "a" / "short.yaml")
        shutil.rmtree(tmp_path / "a" / ".dwqc-cache", ignore_errors=True)  # (the child check
        assert pipeline._partition_beside(loaded, net) is None            # may have removed it)


def test_kpis_carry_the_constant_dosing_yardstick(short_run):
    """kpis.json ``constant_dosing``: the same plant with every booster held at its initial
    value (one EPANET run), what the run has to beat; equal to running controller constant."""
    f, res = short_run
    cd = res.kpis["constant_dosing"]
    loaded, _ = api.load_checked(f)
    sc = loaded.scenario
    assert cd["values_mg_L"] == {b.node: pytest.approx(b.initial if b.initial is not None else
                                                        cd["values_mg_L"][b.node])
                                 for b in sc.boosters}
    const = api.run(f, overrides={"controller": {"type": "constant",
                                                 "values": cd["values_mg_L"]}},
                    baseline=False).kpis
    assert cd["in_band_fraction_overall"] == pytest.approx(const["in_band_fraction_overall"])
    assert cd["chlorine_injected_kg"] == pytest.approx(const["chlorine_injected_kg"])
    assert "constant_dosing" not in const
