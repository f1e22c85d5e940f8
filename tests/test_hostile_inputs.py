"""A hostile-input battery: nothing a user has is lost, overwritten or exposed.

Each case was a data loss, a silently wrong result, a leak or an internal error before; each now
ends in a one-line dwqc error (exit 2) before any work, or in the right result. The battery
refuses early, so it runs in seconds.
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from dwqc_cli import api
from dwqc_cli.cli import app
from dwqc_cli.config import load_scenario
from dwqc_cli.config.models import PipeBreak, PipeLeak, PumpFailure, ValveFault
from dwqc_cli.errors import DwqcError, ScenarioError
from dwqc_cli.io import RUN_MARKER, check_output_target
from dwqc_cli.io.cache import CacheNotice, ENTRY, check_entry, seal
from dwqc_cli.plant import read_network
from dwqc_cli.plant.hydraulic_run import simulate_hydraulics
from dwqc_cli.results import RunDirectory

from conftest import INP, ROOT

runner = CliRunner()
H = 3600.0

SHORT = """\
network: {INP}
time: {duration: 1h, control_step: 5 min}
boosters: [2, 5]
monitored: [3, 4]
evaluation: {start: 0, end: 1h}
controller: {type: none}
outputs: {report: false}
"""


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def scenario(tmp_path: Path, extra: str = "", name: str = "s.yaml", body: str = SHORT) -> Path:
    path = tmp_path / name
    path.write_text(body.replace("{INP}", str(INP)) + textwrap.dedent(extra))
    return path


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` with its bytes (what 'nothing deleted' compares)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def no_traceback(result) -> None:
    assert "Traceback" not in result.output and "internal error" not in result.output, result.output


# --------------------------------------------------------------------------- output safety

@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A user's project: scenarios/, a notes file, a .git; dwqc runs inside it."""
    (tmp_path / "scenarios").mkdir()
    s = scenario(tmp_path / "scenarios")
    (tmp_path / "notes.txt").write_text("my notes\n")
    (tmp_path / ".git").mkdir()
    (tmp_path / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "thesis.tex").write_text("chapter 1\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path, s


@pytest.mark.parametrize("out", [".", "scenarios", "notes.txt", "foreign", "..", "/",
                                 "notes.txt/sub"])
def test_simulate_refuses_to_replace_what_is_not_a_dwqc_run(workdir, out):
    root, s = workdir
    before = tree(root)
    t0 = time.perf_counter()
    r = cli("simulate", "-s", s, "--out", out, "-q")
    assert r.exit_code == 2, r.output
    no_traceback(r)
    assert "(fix:" in r.output
    assert tree(root) == before                     # nothing deleted, moved or added
    assert not list(root.glob(".*.partial-*")) and not list(root.glob(".*.old-*"))
    assert time.perf_counter() - t0 < 5             # refused before any work


def test_nothing_is_written_inside_dwqcs_own_package(workdir):
    """A run directory, a report or a scenario inside the installed dwqc_cli package (new
    paths there included) is refused up front with the fix: results never go among dwqc's
    code, where a reinstall would delete them."""
    from dwqc_cli.io.outputs import PACKAGE_DIR
    root, s = workdir
    before = set(PACKAGE_DIR.rglob("*"))
    for args in (("simulate", "-s", s, "--out", str(PACKAGE_DIR / "newrun"), "-q"),
                 ("report", str(root), "--out", str(PACKAGE_DIR / "r.html")),
                 ("scenario", "new", "--inp", str(INP), "--boosters", "1", "--monitored",
                  "2", "--out", str(PACKAGE_DIR / "x" / "s.yaml")),
                 ("partition", "-s", s, "--out", str(PACKAGE_DIR / "maps")),
                 ("advise", "-s", s, "--state", str(PACKAGE_DIR / "state"))):
        r = cli(*args)
        assert r.exit_code == 2, (args, r.output)
        no_traceback(r)
        assert "inside dwqc's own package" in r.output and "(fix:" in r.output, r.output
    assert set(PACKAGE_DIR.rglob("*")) == before


def test_scenario_name_and_outputs_dir_cannot_point_elsewhere(workdir):
    root, _ = workdir
    before = tree(root)
    for extra in ("name: ../x\n", "name: ..\n", "name: a/b\n",
                  f"outputs: {{dir: {root / 'foreign'}, report: false}}\n"):
        body = SHORT.replace("outputs: {report: false}\n", "") if "outputs" in extra else SHORT
        s = scenario(root / "scenarios", extra, name="bad.yaml", body=body)
        v = cli("validate", s)
        assert v.exit_code == 2, (extra, v.output)
        no_traceback(v)
        r = cli("simulate", "-s", s, "-q")
        assert r.exit_code == 2, (extra, r.output)
        no_traceback(r)
        s.unlink()
    assert tree(root) == before


def test_rerun_into_own_run_directory_works_and_is_marked(workdir):
    root, s = workdir
    out = root / "runs" / "mine"
    for _ in range(2):
        r = cli("simulate", "-s", s, "--out", out, "-q")
        assert r.exit_code == 0, r.output
        assert (out / RUN_MARKER).is_file() and (out / "kpis.json").is_file()
    assert check_output_target(out) == out.resolve()


def test_unwritable_or_linked_targets_are_refused(tmp_path, monkeypatch):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    with pytest.raises(ScenarioError, match="symbolic link"):
        check_output_target(tmp_path / "link")
    monkeypatch.setattr(os, "access", lambda *a, **k: False)
    with pytest.raises(ScenarioError, match="cannot write"):
        check_output_target(tmp_path / "new")


def test_run_directory_never_replaces_a_directory_that_appeared_meanwhile(tmp_path):
    target = tmp_path / "run"
    rd = RunDirectory(target)
    rd.write_text("kpis.json", "{}")
    target.mkdir()
    (target / "precious.txt").write_text("keep me")
    with pytest.raises(ScenarioError, match="not a dwqc run directory"):
        rd.commit()
    assert (target / "precious.txt").read_text() == "keep me"
    assert not rd.staging.exists()
    with pytest.raises(ScenarioError):
        RunDirectory(tmp_path / "run")


def test_batch_refuses_a_foreign_directory_and_keeps_runs_inside(workdir):
    root, s = workdir
    before = tree(root)
    with pytest.raises(ScenarioError, match="not a dwqc batch directory"):
        api.batch([s], root / "foreign")
    with pytest.raises(ScenarioError):
        api.batch([s], root)
    assert tree(root) == before
    dot = scenario(root / "scenarios", name="..yaml")          # stem '.', no name given
    from dwqc_cli.batch import expand
    from dwqc_cli.batch.execute import run_dir
    spec = expand([dot])[0]
    assert run_dir(root / "b", spec).resolve().parent == (root / "b" / "runs").resolve()
    from dataclasses import replace

    from dwqc_cli.batch.runner import run_batch
    with pytest.raises(DwqcError, match="outside"):
        run_batch([replace(spec, run_id="..")], root / "b2")
    assert not (root / "b2").exists()


# --------------------------------------------------------------------------- faults compose

@pytest.fixture(scope="module")
def net():
    return read_network(INP)


def _hyd(net, faults):
    return simulate_hydraulics(net.path, faults, duration_s=8 * H, control_step_s=300, network=net)


def test_overlapping_pipe_breaks_are_one_break_over_the_union(net):
    two = _hyd(net, [PipeBreak(id="a", type="pipe_break", link="17", start=1 * H, end=3 * H),
                     PipeBreak(id="b", type="pipe_break", link="17", start=2 * H, end=4 * H)])
    one = _hyd(net, [PipeBreak(id="u", type="pipe_break", link="17", start=1 * H, end=4 * H)])
    j = net.link_index("17")
    during = (two.times >= 1 * H) & (two.times < 4 * H)
    assert np.all(two.flow[during, j] == 0.0)
    assert np.all(np.abs(two.flow[two.times >= 4 * H, j]) > 1e-3)     # reopened at the end
    assert np.array_equal(two.times, one.times)
    assert np.allclose(two.flow, one.flow, atol=1e-9, rtol=0)         # EPANET agrees throughout


def test_overlapping_pump_failures_and_valve_faults_compose(net):
    two = _hyd(net, [PumpFailure(id="a", type="pump_failure", link="201", start=1 * H, end=3 * H),
                     PumpFailure(id="b", type="pump_failure", link="201", start=2 * H, end=4 * H),
                     ValveFault(id="c", type="valve_fault", link="22", status="closed",
                                start=1 * H, end=3 * H),
                     ValveFault(id="d", type="valve_fault", link="22", status="closed",
                                start=2 * H, end=5 * H)])
    one = _hyd(net, [PumpFailure(id="u", type="pump_failure", link="201", start=1 * H, end=4 * H),
                     ValveFault(id="v", type="valve_fault", link="22", status="closed",
                                start=1 * H, end=5 * H)])
    assert np.array_equal(two.times, one.times)
    assert np.allclose(two.flow, one.flow, atol=1e-9, rtol=0)
    p = net.link_index("201")
    assert np.all(two.flow[two.times >= 4 * H, p] > 0.1)               # pattern back after repair


def test_closed_wins_over_stuck_open_and_the_original_comes_back(net):
    mixed = _hyd(net, [PipeBreak(id="a", type="pipe_break", link="17", start=1 * H, end=3 * H),
                       ValveFault(id="b", type="valve_fault", link="17", status="open",
                                  start=2 * H, end=4 * H)])
    j = net.link_index("17")
    assert np.all(mixed.flow[(mixed.times >= 1 * H) & (mixed.times < 3 * H), j] == 0.0)
    assert np.all(np.abs(mixed.flow[mixed.times >= 3 * H, j]) > 1e-3)
    assert np.all(mixed.status[mixed.times >= 4 * H, j] == 1)


def test_overlapping_leaks_add_their_coefficients_and_the_emitter_is_restored(net):
    kw = dict(type="pipe_leak", link="14")
    over = _hyd(net, [PipeLeak(id="a", coefficient=0.2, start=1 * H, end=3 * H, **kw),
                      PipeLeak(id="b", coefficient=0.3, start=2 * H, end=4 * H, **kw)])
    seq = _hyd(net, [PipeLeak(id="x", coefficient=0.2, start=1 * H, end=2 * H, **kw),
                     PipeLeak(id="y", coefficient=0.5, start=2 * H, end=3 * H, **kw),
                     PipeLeak(id="z", coefficient=0.3, start=3 * H, end=4 * H, **kw)])
    base = _hyd(net, [])
    assert np.allclose(over.flow, seq.flow, atol=1e-9, rtol=0)
    i = net.node_index(net.link_ends("14")[1])
    # repaired at 4 h: EPANET's emitter outflow then decays by half per hydraulic step
    after = over.times >= 6 * H
    assert np.allclose(over.demand[after, i], base.demand[after, i], atol=1e-5)   # no leak left
    assert np.all(over.demand[(over.times >= 2 * H) & (over.times < 3 * H), i]
                  > base.demand[(base.times >= 2 * H) & (base.times < 3 * H), i] + 1e-3)


def test_disagreeing_overlapping_valve_faults_are_refused(tmp_path):
    s = scenario(tmp_path, """\
        faults:
          - {id: shut, type: valve_fault, link: 22, status: closed, start: "0:10", end: "0:40"}
          - {id: open, type: valve_fault, link: 22, status: open, start: "0:20", end: "0:50"}
        """)
    problems = api.validate(s)
    assert any("overlaps" in p and "open" in p and "shut" in p for p in problems), problems


# --------------------------------------------------------------------------- inputs in lane

def test_extends_reads_only_regular_yaml_files_and_never_echoes_them(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("root:TOPSECRET:19000:0:99999:7:::\nuser:TOPSECRET2:1:2:3\n")
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    (tmp_path / "zero.yaml").symlink_to("/dev/zero")
    sneaky = tmp_path / "sneaky.yaml"
    sneaky.write_text("TOPSECRET line one\nTOPSECRET line two\n")
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * (2 << 20) + "\n")
    t0 = time.perf_counter()
    for target in (secret, "/etc/shadow", "/dev/zero", fifo, tmp_path / "zero.yaml", sneaky, big,
                   tmp_path, "missing.yaml"):
        s = scenario(tmp_path, f"extends: '{target}'\n")
        with pytest.raises(ScenarioError) as e:
            load_scenario(s)
        assert "TOPSECRET" not in str(e.value) and "root:" not in str(e.value)
    assert time.perf_counter() - t0 < 2


def test_duplicate_keys_name_both_lines(tmp_path):
    s = scenario(tmp_path, "controller: {type: none}\n")
    with pytest.raises(ScenarioError, match=r"duplicate key 'controller' at line 6 and line 8"):
        load_scenario(s)


@pytest.mark.parametrize("text", [
    "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{n}: &{n} [{', '.join(['*' + p] * 10)}]\n" for p, n in zip("abcdef", "bcdefg")),
    "a: &a [*a]\n",
    "a: " + "[" * 3000 + "]" * 3000 + "\n",
    "network: !!python/object/apply:os.system ['touch PWNED']\n",
    "\x00\x01binary",
])
def test_yaml_bombs_and_tricks_are_refused(tmp_path, text, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = tmp_path / "s.yaml"
    p.write_text("network: x.inp\n" + text if not text.startswith("network") else text)
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError):
        load_scenario(p)
    assert time.perf_counter() - t0 < 2 and not (tmp_path / "PWNED").exists()


def test_huge_runs_are_refused_up_front_with_the_estimate(workdir, monkeypatch):
    root, _ = workdir
    s = scenario(root / "scenarios", name="long.yaml",
                 body=SHORT.replace("duration: 1h", "duration: 999999900"))
    problems = api.validate(s)
    assert any("days" in p and "366" in p for p in problems), problems
    assert any("control steps" in p and "100000" in p for p in problems), problems
    t0 = time.perf_counter()
    r = cli("simulate", "-s", s, "-q")
    assert r.exit_code == 2 and time.perf_counter() - t0 < 5, r.output
    no_traceback(r)
    from dwqc_cli.config import checks
    monkeypatch.setattr(checks, "MAX_RECORD_BYTES", 1 << 10)
    problems = api.validate(scenario(root / "scenarios"))
    assert any("GiB" in p and "steps x" in p for p in problems), problems


@pytest.mark.parametrize("extra", ["controller: {type: rfmpc}\nmonitored: []\n",
                                   "controller: {type: rfmpc}\nboosters: []\n",
                                   "controller: {type: pi}\nmonitored: []\n"])
def test_validate_finds_what_simulate_would_trip_on(workdir, extra):
    root, _ = workdir
    key = "monitored" if "monitored" in extra else "boosters"
    body = "".join(ln for ln in SHORT.splitlines(keepends=True)
                   if not ln.startswith(("controller", key)))
    s = scenario(root / "scenarios", extra, name="empty.yaml", body=body)
    problems = api.validate(s)
    assert any(key in p and "at least one" in p for p in problems), problems
    r = cli("simulate", "-s", s, "-q")
    assert r.exit_code == 2, r.output
    no_traceback(r)


# --------------------------------------------------------------------------- caches are data

@pytest.fixture(scope="module")
def loaded_net():
    loaded = load_scenario(ROOT / "scenarios" / "pipe17_break.yaml")
    return loaded, read_network(loaded.scenario.network)


def _copy_scenario(tmp_path: Path, loaded) -> object:
    """The scenario as if it lived in tmp_path (its cache then goes there)."""
    from dataclasses import replace
    return replace(loaded, path=tmp_path / "s.yaml")


def test_partition_cache_is_verified_data_never_a_pickle(tmp_path, loaded_net):
    from dwqc_cli.partition.cache import cached_partition, entry_dir, partition_key
    loaded, net = loaded_net
    mine = _copy_scenario(tmp_path, loaded)
    first = cached_partition(mine, net)
    d = entry_dir(mine, net)
    assert check_entry(d, d.name) is None
    assert not list(tmp_path.rglob("*.pkl"))
    assert {p.name for p in d.iterdir()} == {ENTRY, "partition.json", "arrays.npz"}

    # an old-style crafted pickle beside it is never loaded
    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'PWNED'}",))
    (d.parent / f"{partition_key(mine, net)}.pkl").write_bytes(pickle.dumps(Boom()))

    # corrupt, then foreign-but-resealed entries: one notice each, rebuilt, same answer
    for spoil in ("truncate", "foreign"):
        p = d / "partition.json"
        if spoil == "truncate":
            p.write_bytes(p.read_bytes()[:50])
        else:
            p.write_text('{"$class": "os.system", "fields": {}}')
            seal(d, d.name)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            again = cached_partition(mine, net)
        notes = [x for x in w if issubclass(x.category, CacheNotice)]
        assert len(notes) == 1 and "discarded" in str(notes[0].message)
        assert again.to_json() == first.to_json()
        assert check_entry(d, d.name) is None
    assert not (tmp_path / "PWNED").exists()


def _tiny_model(state="normal"):
    from dwqc_cli.identify.model import StateModel, Terms
    t = Terms(*(np.zeros(1, dtype=int) for _ in range(4)), np.ones(1), np.zeros(1), np.ones(1) * 2)
    return StateModel(state=state, boosters=("2",), booster_types=("SETPOINT",), nodes=("3",),
                      control_step_s=300.0, n_steps=3, terms=t, free=np.zeros((3, 1)),
                      free_lo=np.zeros((3, 1)), free_hi=np.ones((3, 1)))


@pytest.mark.parametrize("spoil", ["truncate_npz", "edit_npz", "truncate_manifest", "unsealed",
                                   "other_key"])
def test_identification_cache_entries_are_verified(tmp_path, spoil):
    import json

    from dwqc_cli.identify.artifacts import CACHE_DIR, load_models
    key = "0123456789abcdef0123456789abcdef"
    d = tmp_path / CACHE_DIR / "identify" / key
    (d / "models").mkdir(parents=True)
    _tiny_model().save(d / "models" / "normal")
    (d / "manifest.json").write_text(json.dumps({"states": ["normal"]}))
    seal(d, key)
    assert set(load_models(d)) == {"normal"}
    npz = d / "models" / "normal.npz"
    if spoil == "truncate_npz":
        npz.write_bytes(npz.read_bytes()[:40])
    elif spoil == "edit_npz":                      # well-formed, different numbers
        m = _tiny_model()
        m.free_hi[:] = 99.0
        m.save(d / "models" / "normal")
    elif spoil == "truncate_manifest":
        (d / "manifest.json").write_text('{"sta')
    elif spoil == "unsealed":
        (d / ENTRY).unlink()
    else:
        seal(d, "f" * 32)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert load_models(d) is None
    assert sum(issubclass(x.category, CacheNotice) for x in w) == 1
    assert not d.exists()                          # discarded: the caller identifies again


def test_cache_keys_cover_the_plant_sources():
    from dwqc_cli.identify.artifacts import code_sha256
    from dwqc_cli.partition import cache as pcache
    from dwqc_cli.sources import sources_sha256
    assert code_sha256() == sources_sha256("identify", "partition", "hydraulics", "plant")
    assert pcache._CODE_SHA == sources_sha256("partition", "hydraulics", "plant")


# --------------------------------------------------------------------------- messages, temp

def test_paths_with_rich_markup_print_as_they_are(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    weird = tmp_path / "a[/]b" / "[bold]c"
    weird.mkdir(parents=True)
    s = scenario(weird)
    r = cli("validate", s)
    assert r.exit_code == 0 and "[/]" in r.output and "[bold]c" in r.output, r.output
    r = cli("validate", weird / "missing.yaml")
    assert r.exit_code == 2 and "a[/]b/[bold]c/missing.yaml" in r.output, r.output
    no_traceback(r)
    r = cli("simulate", "-s", s, "--out", weird / "run[/]x", "-q")
    assert r.exit_code == 0 and "run[/]x" in r.output.replace("\n", ""), r.output


def test_dead_processes_epanet_temp_dirs_are_swept(tmp_path):
    from dwqc_cli.plant._toolkit import sweep_temp_dirs
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    gone = tmp_path / f"dwqc-epanet-{dead.pid}-abc"
    alive = tmp_path / f"dwqc-epanet-{os.getpid()}-def"
    for d in (gone, alive):
        d.mkdir()
        (d / "run.rpt").write_text("x" * 100)
    assert sweep_temp_dirs(tmp_path) == [gone]
    assert alive.exists() and not gone.exists()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signals_remove_the_epanet_temp_dir(tmp_path, sig):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    s = scenario(tmp_path, name="long.yaml", body=SHORT.replace("duration: 1h", "duration: 300d")
                 .replace("end: 1h", "end: 300d"))
    env = dict(os.environ, TMPDIR=str(tmp))
    # the default SIGINT action in the child: a test run started in the background by a shell
    # without job control inherits SIGINT ignored, and Python then keeps it ignored
    p = subprocess.Popen([sys.executable, "-m", "dwqc_cli", "simulate", "-s", str(s), "--out",
                          str(tmp_path / "run"), "-q"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 30
    held = 0                     # the closed loop holds its project (reading the network is brief)
    while held < 5 and time.time() < deadline and p.poll() is None:
        held = held + 1 if list(tmp.glob(f"dwqc-epanet-{p.pid}-*")) else 0
        time.sleep(0.05)
    assert held == 5 and p.poll() is None, "the run never held an EPANET project"
    p.send_signal(sig)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 130, out
    assert not list(tmp.glob("dwqc-epanet-*")), os.listdir(tmp)
    assert not (tmp_path / "run").exists() and not list(tmp_path.glob(".run.partial-*"))


# --------------------------------------------------------------------------- property tests

_KEYS = ["network", "name", "extends", "time", "duration", "control_step", "boosters",
         "monitored", "band", "controller", "type", "faults", "outputs", "dir", "quality",
         "evaluation", "start", "end", "node", "link", "rfmpc", "none", "pipe_break", "<<"]
_scalars = (st.none() | st.booleans() | st.integers(-10**12, 10**12)
            | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
            | st.sampled_from(["48h", "5 min", "10:00", "../x", "..", "/", "x.inp", "a.yaml",
                               "\x00", "[bold]", "rfmpc", "none", "pipe_break"]))
_docs = st.recursive(_scalars, lambda kids: st.lists(kids, max_size=4)
                     | st.dictionaries(st.sampled_from(_KEYS) | st.text(max_size=6), kids,
                                       max_size=5), max_leaves=25)
_TOP = ["name", "time", "boosters", "monitored", "band", "controller", "faults", "outputs",
        "quality", "evaluation", "uncertainty", "extends", "description"]
_scenarios = st.fixed_dictionaries({"network": st.just(str(INP)) | _scalars},
                                   optional={k: _docs for k in _TOP})


def _load_only_dwqc_errors(path: Path) -> None:
    try:
        load_scenario(path)
    except DwqcError:
        pass


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=_scenarios | _docs | st.text(max_size=200))
def test_loader_raises_only_dwqc_errors_on_random_documents(tmp_path, doc):
    p = tmp_path / "r.yaml"
    text = doc if isinstance(doc, str) else yaml.safe_dump(doc)
    p.write_bytes(text.encode("utf-8", errors="replace"))
    _load_only_dwqc_errors(p)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(chain=st.lists(st.tuples(_scenarios, st.integers(-6, 5)), min_size=1, max_size=5))
def test_loader_raises_only_dwqc_errors_on_random_extends_chains(tmp_path, chain):
    names = [f"c{k}.yaml" for k in range(len(chain))]
    specials = {-1: "missing.yaml", -2: "/dev/null", -3: "c0.txt", -4: ".", -5: "a\x00.yaml",
                -6: "/etc/passwd"}
    (tmp_path / "c0.txt").write_text("not: yaml: at: all\n")
    for k, (doc, link) in enumerate(chain):
        data = dict(doc)
        if link in specials:
            data["extends"] = specials[link]
        elif link < len(chain):
            data["extends"] = names[link]
        (tmp_path / names[k]).write_text(yaml.safe_dump(data))
    _load_only_dwqc_errors(tmp_path / names[0])


def test_identification_output_never_writes_into_a_foreign_directory(tmp_path, loaded_net):
    from dwqc_cli.identify.artifacts import write_results
    from dwqc_cli.identify.pipeline import Settings
    loaded, net = loaded_net
    (tmp_path / "thesis").mkdir()
    (tmp_path / "thesis" / "fit.json").write_text("my own fit\n")
    for out in (tmp_path / "thesis", tmp_path / "thesis" / "fit.json"):
        with pytest.raises(ScenarioError):
            write_results(out, loaded, net, Settings(), [], 0.0)
    assert tree(tmp_path) == {"thesis/fit.json": b"my own fit\n"}


def test_identify_refuses_a_foreign_out_directory_before_any_work(workdir):
    root, s = workdir
    before = tree(root)
    t0 = time.perf_counter()
    r = cli("identify", "--scenario", s, "--out", root / "foreign")
    assert r.exit_code == 2 and "not a dwqc identification directory" in r.output, r.output
    assert time.perf_counter() - t0 < 5
    no_traceback(r)
    assert tree(root) == before


_plain = st.recursive(
    st.none() | st.booleans() | st.integers(-2**60, 2**60) | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=3) | st.tuples(kids, kids)
    | st.dictionaries(st.text(max_size=4) | st.integers(-5, 5), kids, max_size=3), max_leaves=15)


@settings(max_examples=150, deadline=None)
@given(obj=_plain, arr=st.lists(st.floats(allow_nan=False), max_size=6),
       odd=st.lists(st.sampled_from([float("nan"), float("inf"), -float("inf"), 1.5]),
                    max_size=4))
def test_cache_codec_round_trips_plain_data(obj, arr, odd):
    import json

    from dwqc_cli.io.codec import dumps, loads
    text, npz = dumps({"obj": obj, "arr": np.array(arr), "odd": odd})
    json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))   # strict JSON
    back = loads(text, npz, allowed={})
    assert back["obj"] == obj and np.array_equal(back["arr"], np.array(arr))
    assert repr(back["odd"]) == repr(odd)              # NaN and infinities come back exactly


@settings(max_examples=200, deadline=None)
@given(tree_=_docs)
@example(tree_={"$tuple": None})              # (found by hypothesis: a TypeError escaped)
@example(tree_={"$dict": [[1]]})
@example(tree_={"$set": [{"$dict": []}]})
@example(tree_={"$tuple": [1, {"$set": [2, 3]}]})
def test_cache_codec_refuses_anything_it_did_not_write(tree_):
    import json

    from dwqc_cli.io.codec import CodecError, dumps, loads
    from dwqc_cli.partition.zones import Thresholds
    _, empty_npz = dumps(None)
    text = json.dumps(tree_, default=str).encode()
    try:
        got = loads(text, empty_npz, allowed={"x.Thresholds": Thresholds})
    except CodecError:
        return
    # what it accepts is plain data (what the codec itself writes for tuples, sets, dicts
    # with other keys, paths and non-finite floats included), with no object made from it
    assert _plain(got)


@pytest.mark.parametrize("tree_", [
    {"$tuple": None}, {"$set": 3}, {"$dict": [[1]]}, {"$dict": [[{"$dict": []}, 1]]},
    {"$set": [{"$dict": []}]}, {"$path": 3}, {"$tuple": [1], "$x": 1},
    {"$class": "x.Thresholds"}, {"$ref": "net", "x": 1}])
def test_cache_codec_refuses_wrong_shapes_of_what_it_writes(tree_):
    """Each of these has the tag the codec writes with a payload it never writes: refused
    (CodecError), never a TypeError or an object; so is nesting deeper than any cache."""
    import json
    from dwqc_cli.io.codec import CodecError, dumps, loads
    _, empty_npz = dumps(None)
    with pytest.raises(CodecError):
        loads(json.dumps(tree_).encode(), empty_npz, allowed={})
    deep = '{"$tuple":[' * 3000 + "1" + "]}" * 3000
    with pytest.raises(CodecError):
        loads(deep.encode(), empty_npz, allowed={})


def _plain(v) -> bool:
    from pathlib import PurePath
    if v is None or isinstance(v, (bool, int, float, str, PurePath)):
        return True
    if isinstance(v, (list, tuple, set, frozenset)):
        return all(_plain(x) for x in v)
    if isinstance(v, dict):
        return all(_plain(k) and _plain(x) for k, x in v.items())
    return False


def test_report_never_replaces_a_file_it_did_not_write(tmp_path):
    """``dwqc report --out FILE``: an existing foreign file, a directory or a link is refused
    (exit 2, before any work, the file untouched); a report dwqc wrote may be replaced."""
    from dwqc_cli.io import check_report_target
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    r = CliRunner().invoke(app, ["report", str(tmp_path / "no-such-run"), "--out", str(notes)])
    assert r.exit_code == 2 and "not a report dwqc wrote" in r.output
    assert notes.read_text() == "my notes\n"
    link = tmp_path / "link.html"
    link.symlink_to(notes)
    for bad in (tmp_path, link):
        with pytest.raises(ScenarioError):
            check_report_target(bad)
    own = tmp_path / "old_report.html"
    own.write_text('<!doctype html><html><head><meta name="dwqc-plots" content="x"></head></html>')
    assert check_report_target(own) == own
    assert check_report_target(tmp_path / "new.html") == tmp_path / "new.html"


def test_element_ids_with_markup_print_as_they_are():
    """Node, booster and fault ids come from the user's files: a table never reads them as
    rich markup (an id like 'J[bold]' or '[/]' prints literally, no error)."""
    from types import SimpleNamespace
    from rich.console import Console
    from dwqc_cli.cli.partition import state_table
    sp = SimpleNamespace(name="pipe[/]x", active_faults=["f[bold]"], controls={"B[red]": ["N[/]1"]},
                         delay_min={"B[red]": {"N[/]1": (2.0, 3.0)}},
                         impact={"B[red]": {"N[/]1": (0.5, 0.6)}}, zone_state={"B[red]": "normal"},
                         critical_pipes=[], uncontrolled=["U[/]"], regions=[["B[red]"]])
    con = Console(record=True, width=200)
    con.print(state_table(sp))
    text = con.export_text()
    for literal in ("pipe[/]x", "f[bold]", "B[red]", "N[/]1", "U[/]"):
        assert literal in text
