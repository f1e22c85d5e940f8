"""Into operation, against EPANET: `dwqc export` replays in plain owa-epanet, `dwqc advise` fed
a run's measurements gives the run's set-points again, survives kill -9, and keeps the band
with bad data in the loop. Runs are short (2-4 h, 2 h horizons, faults moved early) so the
identification and the loops take seconds; every claim is on the shortened scenario."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from dwqc_cli import api
from dwqc_cli.cli import app
from dwqc_cli.operation import Advisor, StateError
from dwqc_cli.operation.replay import batches, readings_of_run
from dwqc_cli.plant import plain_epanet_quality

ROOT = Path(__file__).resolve().parents[1]
SC = ROOT / "scenarios"
NOISE = "".join(f"\n  - {{id: noise{n}, type: sensor_fault, node: {n}, variable: chlorine, "
                f"kind: noise, magnitude: 0.004, seed: {n}, start: \"0:00\"}}" for n in (3, 9, 11, 16))
SHORT = """
extends: {base}
time: {{duration: {dur}, control_step: 5 min}}
evaluation: {{start: 0h, end: {dur}}}
controller:
  prediction_horizon: 2h
  control_horizon: 2h
  move_blocking: 6
"""


def _short(tmp: Path, base: str, dur: str, faults: str = "", extra: str = "") -> Path:
    f = tmp / f"{Path(base).stem}_short.yaml"
    f.write_text(textwrap.dedent(SHORT.format(base=SC / base, dur=dur)) + extra
                 + (f"faults:{faults}\n" if faults else ""))
    return f


@pytest.fixture(scope="module")
def normal_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("advise_normal")
    f = _short(d, "normal.yaml", "2h", NOISE)
    res = api.simulate(f, d / "run", report=False)
    return f, res


@pytest.fixture(scope="module")
def residual_run(tmp_path_factory):
    """pipe17_break.yaml with the residual detector, the break moved to 1:00-2:00 of 3 h."""
    d = tmp_path_factory.mktemp("advise_residual")
    f = _short(d, "pipe17_break_residual.yaml", "3h", NOISE + "\n  - {id: pipe17, type: "
               "pipe_break, link: 17, start: \"1:00\", end: \"2:00\"}")
    res = api.simulate(f, d / "run", report=False)
    return f, res


def _monitored_chlorine(run_dir: Path) -> pd.DataFrame:
    ts = pd.read_parquet(run_dir / "timeseries.parquet")
    m = ts[(ts["variable"] == "chlorine_mg_L") & (ts["role"] == "monitored")]
    return m.pivot(index="time_s", columns="element", values="value")


def _export_matches(run_dir: Path, out: Path) -> float:
    r = CliRunner().invoke(app, ["export", str(run_dir), "--inp", str(out)])
    assert r.exit_code == 0, r.output
    text = out.read_text()
    assert text.startswith("; dwqc export of run") and "DWQC_" in text
    run = _monitored_chlorine(run_dir)
    t, q = plain_epanet_quality(out, list(run.columns))      # owa-epanet alone, nothing set
    plain = pd.DataFrame(q, index=t, columns=run.columns)
    assert set(run.index) <= set(plain.index)
    return float(np.abs(plain.loc[run.index].to_numpy() - run.to_numpy()).max())


def test_export_replays_in_plain_epanet_normal(normal_run, tmp_path):
    _, res = normal_run
    u = res.record.injection
    assert np.ptp(u[:-1], axis=0).max() > 0.01          # a real schedule, not a constant
    assert _export_matches(res.run_dir, tmp_path / "normal.inp") <= 1e-3
    # the comparison can fail: the same network with the boosters at their initial values
    # (no schedule) is far from the run
    from dwqc_cli.plant.export import write_schedule_inp
    loaded, net = api.load_checked(res.run_dir / "scenario.resolved.yaml")
    flat = np.tile(u[0], (len(u) - 1, 1)) * 0.5
    write_schedule_inp(loaded.scenario, net, flat, tmp_path / "flat.inp")
    run = _monitored_chlorine(res.run_dir)
    t, q = plain_epanet_quality(tmp_path / "flat.inp", list(run.columns))
    assert np.abs(pd.DataFrame(q, index=t).loc[run.index].to_numpy() - run.to_numpy()).max() > 0.01


def test_export_replays_in_plain_epanet_generated_net3(tmp_path):
    out = tmp_path / "net3.yaml"
    api.scenario_new(ROOT / "inp" / "Net3.inp", 3, 6, out, duration_h=6)
    res = api.simulate(out, tmp_path / "run", report=False)
    assert np.ptp(res.record.injection[:-1], axis=0).max() > 0.01
    # Net3's demand patterns are hourly: the export resamples them onto the 5 min grid
    assert _export_matches(res.run_dir, tmp_path / "net3.inp") <= 1e-3
    r = CliRunner().invoke(app, ["export", str(tmp_path), "--inp", str(tmp_path / "x.inp")])
    assert r.exit_code == 2 and "not a dwqc run directory" in r.output


def _replay(scenario: Path, run_dir: Path, state: Path, cli_last: int = 0) -> list[dict]:
    """Feed the run's measurements step by step; the last ``cli_last`` steps through `dwqc
    advise` (a CSV file each, set-points read back from its CSV output)."""
    adv = Advisor(scenario, state)
    out = []
    steps = [(t, rows) for t, rows in batches(readings_of_run(run_dir)) if t < adv.n_steps * adv.dt]
    for i, (t, rows) in enumerate(steps):
        if i < len(steps) - cli_last:
            sp = adv.step(t, rows)
            out.append({"u": sp.values, "audit": sp.audit})
            continue
        f = state.parent / f"m{i}.csv"
        rows.to_csv(f, index=False)
        o = state.parent / f"sp{i}.csv"
        r = CliRunner().invoke(app, ["advise", "--scenario", str(scenario), "--state", str(state),
                                     "--measurements", str(f), "--at", repr(t), "--out", str(o)])
        assert r.exit_code == 0, r.output
        out.append({"u": pd.read_csv(o)["value"].to_numpy(float), "audit": None})
    return out


def test_replay_equals_simulation_normal(normal_run, tmp_path):
    f, res = normal_run
    got = _replay(f, res.run_dir, tmp_path / "state", cli_last=2)
    u = res.record.injection[:len(got)]
    assert len(got) == 24
    assert np.abs(np.array([g["u"] for g in got]) - u).max() <= 1e-9
    assert all(g["audit"]["fallbacks"] == {} for g in got if g["audit"])


def test_replay_equals_simulation_pipe17_residual_detector(residual_run, tmp_path):
    f, res = residual_run
    got = _replay(f, res.run_dir, tmp_path / "state", cli_last=1)
    u = res.record.injection[:len(got)]
    assert np.abs(np.array([g["u"] for g in got]) - u).max() <= 1e-9
    # the detection and the switches at the same steps: the supervisor's zone rows per step
    states = pd.read_parquet(res.run_dir / "states.parquet")
    assert (states["faults"].astype(str).str.contains("pipe17")).any()     # it detected
    bodies = [json.loads((tmp_path / "state" / "steps" / f"{k:08d}.json").read_text())["body"]
              for k in range(len(got))]
    for b in bodies:
        ours = pd.DataFrame(b["state"]["rows"])
        theirs = states[np.isclose(states["time_s"], b["time_s"])]
        assert list(ours["state"]) == list(theirs["state"]), b["step"]
        assert list(ours["phase"]) == list(theirs["phase"]), b["step"]
        assert np.allclose(ours["omega"].astype(float), theirs["omega"].astype(float),
                           atol=1e-12, equal_nan=True)


CHILD = r"""
import os, sys, signal
import pandas as pd
from dwqc_cli.operation import Advisor
from dwqc_cli.operation import state as st
scenario, state, mfile, t, kill_at = sys.argv[1:6]
writes = {"n": 0}
real = st.atomic_write_text
def dying(path, text):
    writes["n"] += 1
    if kill_at == f"write{writes['n']}":
        if kill_at == "write1":          # the step file half-written under its temporary name
            open(str(path) + ".tmp-partial", "w").write(text[: len(text) // 2])
        os.kill(os.getpid(), signal.SIGKILL)
    return real(path, text)
st.atomic_write_text = dying
sp = Advisor(scenario, state).step(float(t), pd.read_csv(mfile))
print(" ".join(repr(float(v)) for v in sp.values))
if kill_at == "after":
    os.kill(os.getpid(), signal.SIGKILL)
"""


def test_kill_9_between_and_during_advise_calls(normal_run, tmp_path):
    f, res = normal_run
    steps = list(batches(readings_of_run(res.run_dir)))[:8]
    child = tmp_path / "child.py"
    child.write_text(CHILD)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    state = tmp_path / "state"
    # kill -9 while writing step 2's file, between step 3's file and its head, and right
    # after step 5 was answered; each time the next call (a new process) goes on
    plan = {2: "write1", 3: "write2", 5: "after"}
    got = []
    for i, (t, rows) in enumerate(steps):
        m = tmp_path / f"m{i}.csv"
        rows.to_csv(m, index=False)
        for kill_at in ([plan[i]] if i in plan else []) + ["none"]:
            r = subprocess.run([sys.executable, str(child), str(f), str(state), str(m), repr(t),
                                kill_at], env=env, capture_output=True, text=True, timeout=300)
            if kill_at != "none":
                assert r.returncode == -signal.SIGKILL, r.stderr
                continue
            assert r.returncode == 0, r.stderr
            got.append([float(x) for x in r.stdout.split()])
    assert np.abs(np.array(got) - res.record.injection[:len(got)]).max() <= 1e-9
    # the audit log has no torn line, and the killed-after step 5 answered twice the same
    lines = (state / "audit.jsonl").read_text().splitlines()
    assert all(json.loads(x) for x in lines)
    assert sum(json.loads(x)["step"] == 5 for x in lines) == 2
    # a state of another version is refused, in one line
    head = json.loads((state / "state.json").read_text())
    (state / "state.json").write_text(json.dumps({**head, "version": 0}))
    with pytest.raises(StateError, match="state version 0.*older dwqc"):
        Advisor(f, state).step(steps[-1][0], steps[-1][1])


def test_concurrent_calls_on_one_state_directory(normal_run, tmp_path):
    """Two processes advising the same steps at once on one directory: one log, same answers."""
    f, res = normal_run
    steps = list(batches(readings_of_run(res.run_dir)))[:6]
    child = tmp_path / "child.py"
    child.write_text(CHILD)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    state = tmp_path / "state"
    for i, (t, rows) in enumerate(steps):
        m = tmp_path / f"m{i}.csv"
        rows.to_csv(m, index=False)
        procs = [subprocess.Popen([sys.executable, str(child), str(f), str(state), str(m), repr(t),
                                   "none"], env=env, stdout=subprocess.PIPE, text=True)
                 for _ in range(2)]
        outs = [p.communicate(timeout=300)[0] for p in procs]
        assert all(p.returncode == 0 for p in procs)
        assert outs[0] == outs[1]
    head = json.loads((state / "state.json").read_text())
    assert head["n_steps"] == len(steps)


def _rows(t: float, meas, sc, net) -> pd.DataFrame:
    """What a SCADA export of the plant's measurements at ``t`` holds (CSV rows)."""
    rows = [(t, n, "chlorine", float(v), "mg/L") for n, v in zip(sc.monitored_ids, meas.chlorine)]
    rows += [(t, b, "chlorine", float(meas.node_quality[net.node_index(b)]), "mg/L")
             for b in sc.booster_ids]
    rows += [(t, b, "injection", float(v), "mg/L") for b, v in zip(sc.booster_ids, meas.injection)]
    rows += [(t, lk, "flow", float(q), net.flow_units) for lk, q in zip(net.link_ids, meas.flow)]
    return pd.DataFrame(rows, columns=["time", "element", "quantity", "value", "unit"])


def test_plant_in_the_loop_with_bad_data_pipe17_break(tmp_path):
    """EPANET played by the test, driven by the advisor's set-points, the measurements written
    to a CSV file per step with 5 % of the rows dropped, node 11's sensor stuck 5:00-7:00, the
    4:30 batch delivered late (with the next one) and the 6:00 batch twice. pipe17_break.yaml
    shortened to 8 h, the break moved to 4:00-6:00, the band counted from 3:00."""
    from dwqc_cli.plant import EpanetPlant
    f = _short(tmp_path, "pipe17_break.yaml", "8h", "\n  - {id: pipe17, type: pipe_break, "
               "link: 17, start: \"4:00\", end: \"6:00\"}")
    adv = Advisor(f, tmp_path / "state")
    sc, net = adv.loaded.scenario, adv.net
    lo, hi = np.array([b.u_min for b in sc.boosters]), np.array([b.u_max for b in sc.boosters])
    rng = np.random.default_rng(7)
    dt = adv.dt
    late_k, dup_k = int(4.5 * 3600 / dt), int(6 * 3600 / dt)
    stuck = {"at": None}
    held, audits, pending = [], [], None
    with EpanetPlant(sc, net) as plant:
        meas = plant.reset()
        for k in range(adv.n_steps):
            t = k * dt
            rows = _rows(t, meas, sc, net)
            rows = rows[rng.random(len(rows)) >= 0.05]                # 5 % dropped
            s11 = (rows["element"] == "11") & (rows["quantity"] == "chlorine")
            if 5 * 3600 <= t <= 7 * 3600:
                if stuck["at"] is None and s11.any():
                    stuck["at"] = float(rows.loc[s11, "value"].iloc[0])
                if stuck["at"] is not None:
                    rows.loc[s11, "value"] = stuck["at"]
            if k == dup_k:
                rows = pd.concat([rows, rows])
            if k == late_k:
                pending, rows = rows, rows.iloc[:0]
            elif pending is not None:
                rows, pending = pd.concat([rows, pending]), None
            m = tmp_path / f"m{k:03d}.csv"
            rows.to_csv(m, index=False)
            sp = adv.step(t, m)
            assert np.all(sp.values >= lo - 1e-12) and np.all(sp.values <= hi + 1e-12), k
            audits.append(sp.audit)
            if t >= 3 * 3600:
                held.append((meas.chlorine_true >= sc.band.low - 1e-9)
                            & (meas.chlorine_true <= sc.band.high + 1e-9))
            meas = plant.step(sp.values)
    assert np.mean(held) >= 0.99
    named = {}
    for a in audits:
        for x in a["anomalies"]:
            named.setdefault(x["kind"], set()).update(x["elements"])
    assert "chlorine 11" in named["stuck"]
    assert {"missing", "late", "duplicate"} <= set(named)
    # the late batch is named in the call that brought it; the stuck sensor only in 6:00-7:00
    # (it is flagged once it has stood an hour)
    assert any(x["kind"] == "late" for x in audits[late_k + 1]["anomalies"])
    stuck_steps = [a["step"] for a in audits
                   if any(x["kind"] == "stuck" and "chlorine 11" in x["elements"]
                          for x in a["anomalies"])]
    assert min(stuck_steps) * dt >= 6 * 3600 and max(stuck_steps) * dt <= 7 * 3600
    lines = (tmp_path / "state" / "audit.jsonl").read_text().splitlines()
    assert len(lines) == adv.n_steps


def test_advise_cli_bad_input_is_one_line_and_bad_values_are_named(normal_run, tmp_path):
    f, res = normal_run
    t, rows = batches(readings_of_run(res.run_dir))[0]
    run = CliRunner()
    args = ["advise", "--scenario", str(f), "--state", str(tmp_path / "state"), "--at", "0"]
    # a file that is not a measurements table: one line naming the file, the column, the fix
    (tmp_path / "nocol.csv").write_text("time,element,value\n0,3,0.3\n")
    r = run.invoke(app, args + ["--measurements", str(tmp_path / "nocol.csv")])
    assert r.exit_code == 2 and "nocol.csv" in r.output and "quantity" in r.output
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1
    # a foreign directory as the state: refused, nothing written into it
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    rows.to_csv(tmp_path / "good.csv", index=False)
    r = run.invoke(app, ["advise", "--scenario", str(f), "--state", str(tmp_path / "other"),
                         "--measurements", str(tmp_path / "good.csv")])
    assert r.exit_code == 2 and "not a dwqc advise state directory" in r.output
    assert sorted(p.name for p in (tmp_path / "other").iterdir()) == ["notes.txt"]
    # readings that are wrong are not errors: named in the audit line, the step answered
    bad = rows.copy()
    bad["value"] = bad["value"].astype(object)
    chl = bad.index[bad["quantity"] == "chlorine"]
    bad.loc[chl[0], "value"] = "n/a"
    bad.loc[chl[1], "value"] = 25.0
    bad.loc[chl[2], "unit"] = "furlongs"
    bad.to_csv(tmp_path / "bad.csv", index=False)
    r = run.invoke(app, args + ["--measurements", str(tmp_path / "bad.csv")])
    assert r.exit_code == 0, r.output
    assert "unreadable 2" in r.output and "implausible 1" in r.output
    assert "element,quantity,value,unit,source" in r.output.replace("time,", "")
    sp = pd.read_csv(io.StringIO(r.output[r.output.index("time,element"):]))
    lo = [b.u_min for b in api.load(f).scenario.boosters]
    hi = [b.u_max for b in api.load(f).scenario.boosters]
    assert len(sp) == 8 and ((sp["value"] >= lo) & (sp["value"] <= hi)).all()
