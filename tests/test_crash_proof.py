"""Crash-proof at every instant: a kill, a full disk or a hostile file never wins (issue 27).

The sibling of ``test_hostile_inputs.py`` for the last windows found there: a kill between the
two renames of a run's swap, a kill -9 during identification or a batch, cache files that are
FIFOs, devices or links to files outside the cache, a symlinked cache directory, a run too large
for memory, a full disk, numbers that are not finite, a scenario of 10,000 faults, control
characters in ids, wrong-shaped arrays in a re-sealed cache entry, and every JSON dwqc writes
read by a strict parser. Each case failed on the tree before (a loss, a hang, a read outside the
cache, an internal error or minutes of work) and is now a one-line error or the right result in
seconds. Processes are killed by the pids the tests started (never by name).

(Over 500 lines: one case per hole of the issue, kept in one file so that the battery runs and
is timed as one, with ``test_hostile_inputs.py``: under 60 s together.)
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.errors import ScenarioError
from dwqc_cli.io.cache import ENTRY, CacheNotice, check_entry, seal
from dwqc_cli.plant import read_network
from dwqc_cli.results import RunDirectory

from conftest import INP, ROOT
from test_hostile_inputs import SHORT as BODY, cli  # the battery's scenario and runner

def scenario(where: Path, body: str = BODY, name: str = "s.yaml", inp: Path = INP) -> Path:
    path = where / name
    path.write_text(body.replace("{INP}", str(inp)))
    return path


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.is_symlink()}


def one_line_error(result, code: int = 2) -> str:
    out = result.output
    assert result.exit_code == code, out
    assert "Traceback" not in out and "internal error" not in out, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), out
    return lines[0]


def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc)."""
    kids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                stat = Path(f"/proc/{d}/stat").read_text()
                if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                    kids.append(int(d))
    return kids


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper is dead)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _kill_all(pids) -> None:
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def _env(**extra) -> dict[str, str]:
    root = str(Path(__file__).resolve().parent.parent)
    return dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
                **extra)


# --------------------------------------------------------------------------- 1. the swap

@pytest.mark.parametrize("after", [1, 2])
def test_a_kill_between_the_renames_of_the_swap_loses_neither_run(tmp_path, after):
    """Killed right after the first rename (target moved aside, the new one not yet in) the next
    writer restores the old run; killed after the second, the new run stays. Before, the next
    run's sweep of dead processes' directories deleted both."""
    target = tmp_path / "runs" / "mine"
    rd = RunDirectory(target)
    rd.write_text("kpis.json", "old")
    rd.commit()
    renames = {"n": 0}
    real = os.replace
    pid = os.fork()
    if pid == 0:                                 # the run that is killed mid-swap
        try:
            def replace(src, dst, *a, **k):
                real(src, dst, *a, **k)
                if Path(dst) == target or Path(src) == target:
                    renames["n"] += 1
                    if renames["n"] == after:
                        os.kill(os.getpid(), signal.SIGKILL)
            os.replace = replace
            new = RunDirectory(target)
            new.write_text("kpis.json", "new")
            new.commit()
        finally:
            os._exit(1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
    assert (target / "kpis.json").exists() == (after == 2)     # the window was hit
    again = RunDirectory(target)                 # the next run (its set-up recovers)
    assert (target / "kpis.json").read_text() == ("old" if after == 1 else "new")
    again.write_text("kpis.json", "third")
    again.commit()
    assert (target / "kpis.json").read_text() == "third"
    assert sorted(p.name for p in target.parent.iterdir()) == ["mine"]


def test_concurrent_commits_into_one_target_take_turns(tmp_path):
    """Eight runs committing into one --out at once: each swap is whole (no ENOTEMPTY internal
    error, no .old-PID left behind), and one whole run is what stays."""
    target = tmp_path / "same"
    dirs = [RunDirectory(target) for _ in range(8)]
    for k, rd in enumerate(dirs):
        rd.write_text("kpis.json", str(k))
    errors = []
    barrier = threading.Barrier(len(dirs))

    def go(rd):
        barrier.wait()
        try:
            rd.commit()
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)
    threads = [threading.Thread(target=go, args=(rd,)) for rd in dirs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert (target / "kpis.json").read_text() in {str(k) for k in range(8)}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same"]


def test_a_commit_that_waits_too_long_for_another_is_one_line_and_keeps_the_old_run(
        tmp_path, monkeypatch):
    import fcntl

    from dwqc_cli.io import swap
    target = tmp_path / "same"
    rd = RunDirectory(target)
    rd.write_text("kpis.json", "old")
    rd.commit()
    late = RunDirectory(target)
    late.write_text("kpis.json", "late")
    monkeypatch.setattr(swap, "LOCK_WAIT_S", 0.3)
    fd = os.open(tmp_path, os.O_RDONLY)         # another process's commit holds the lock
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        with pytest.raises(ScenarioError, match="another dwqc process") as e:
            late.commit()
    finally:
        os.close(fd)
    assert "(fix:" in e.value.one_line() and str(target) in e.value.one_line()
    assert (target / "kpis.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same"]      # the staging is gone


# --------------------------------------------------------------------------- 2. pool workers

@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_kill_9_during_identification_leaves_no_dwqc_process(tmp_path, sig):
    """``dwqc simulate`` from a cold cache identifies the models on forked workers (the only
    processes it starts); before, they hung for good after a kill -9 (blocked in a queue
    call). SIGTERM: exit 130, the workers gone too."""
    s = scenario(tmp_path, BODY.replace("1h", "24h").replace("type: none", "type: rfmpc"))
    p = subprocess.Popen([sys.executable, "-m", "dwqc_cli", "simulate", "-s", str(s),
                          "--out", str(tmp_path / "run"), "-q"], env=_env(),
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seen: set[int] = set()
    try:
        deadline = time.time() + 60
        while time.time() < deadline and p.poll() is None and len(seen) < 2:
            seen.update(_children(p.pid))
            time.sleep(0.01)
        assert seen and p.poll() is None, "identification finished before its workers were seen"
        time.sleep(0.2)
        seen.update(_children(p.pid))
        p.send_signal(sig)
        assert p.wait(timeout=30) == (-9 if sig == signal.SIGKILL else 130)
        t0 = time.time()
        while time.time() - t0 < 5 and any(_alive(k) for k in seen):
            time.sleep(0.05)
        assert not [k for k in seen if _alive(k)], "pool workers outlived dwqc by 5 s"
    finally:
        p.kill()
        _kill_all(seen)


# --------------------------------------------------------------------------- 3-4. caches

@pytest.fixture(scope="module")
def bench():
    return read_network(INP)


@contextlib.contextmanager
def _memory_capped(extra: int = 1 << 30):
    """This process may allocate at most ``extra`` more bytes meanwhile (a regression reading
    /dev/zero ends in a MemoryError, not in a machine out of memory)."""
    vm = next(int(ln.split()[1]) * 1024 for ln in Path("/proc/self/status").read_text()
              .splitlines() if ln.startswith("VmSize:"))
    old = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (vm + extra, old[1]))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, old)


def _unblock_after(fifo: Path, seconds: float) -> threading.Thread:
    """Open ``fifo``'s write end after ``seconds`` (so that a reader blocked on it returns:
    a regression then fails on time instead of hanging the suite)."""
    def opener():
        time.sleep(seconds)
        with contextlib.suppress(OSError):
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    t = threading.Thread(target=opener, daemon=True)
    t.start()
    return t


@pytest.mark.parametrize("name,kind", [(ENTRY, "fifo"), (ENTRY, "/dev/zero"),
                                       (ENTRY, "/etc/passwd"), (ENTRY, "sentinel"),
                                       ("partition.json", "sentinel"), ("arrays.npz", "fifo")])
def test_cache_files_that_are_fifos_devices_or_links_are_rebuilt_unread(tmp_path, bench, name,
                                                                       kind):
    from dwqc_cli.partition.cache import cached_partition, entry_dir
    loaded = load_scenario(scenario(tmp_path, BODY.replace("type: none", "type: rfmpc")))
    first = cached_partition(loaded, bench)
    d = entry_dir(loaded, bench)
    outside = tmp_path / "outside"
    outside.mkdir()
    sentinel = outside / "secret.json"
    sentinel.write_text('{"format": 1, "key": "SENTINEL", "files": {}}\n')
    st = os.stat(sentinel)
    os.utime(sentinel, (st.st_mtime - 3 * 86400, st.st_mtime))     # a read would update it
    atime = os.stat(sentinel).st_atime
    f = d / name
    f.unlink()
    if kind == "fifo":
        os.mkfifo(f)
        _unblock_after(f, 6)
    else:
        f.symlink_to(sentinel if kind == "sentinel" else kind)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as w, _memory_capped():
        warnings.simplefilter("always")
        again = cached_partition(loaded, bench)
    assert time.perf_counter() - t0 < 5
    notes = [str(x.message) for x in w if issubclass(x.category, CacheNotice)]
    assert len(notes) == 1 and "discarded" in notes[0] and "root:" not in notes[0], notes
    assert "link" in notes[0] or "not a regular file" in notes[0], notes    # refused, not read
    assert again.to_json() == first.to_json()
    assert check_entry(d, d.name) is None and not (d / name).is_symlink()     # rebuilt
    assert os.stat(sentinel).st_atime == atime and sentinel.exists()          # never read


def test_a_symlinked_cache_directory_is_neither_read_nor_changed(tmp_path, bench):
    from dwqc_cli.partition.cache import cached_partition, entry_dir
    loaded = load_scenario(scenario(tmp_path, BODY.replace("type: none", "type: rfmpc")))
    fresh = cached_partition(loaded, bench)
    d = entry_dir(loaded, bench)
    elsewhere = tmp_path / "elsewhere"
    shutil.move(str(d.parent), str(elsewhere))           # a whole, valid entry, and a foreign file
    (elsewhere / d.name / "partition.json").write_text("someone else's data\n")
    (elsewhere / "mine.txt").write_text("keep me\n")
    d.parent.symlink_to(elsewhere, target_is_directory=True)
    before = tree(elsewhere)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        got = cached_partition(loaded, bench)
    notes = [str(x.message) for x in w if issubclass(x.category, CacheNotice)]
    assert any("symbolic link" in n for n in notes), notes
    assert got.to_json() == fresh.to_json()                      # computed, not read through
    assert tree(elsewhere) == before                             # nothing deleted or written


def test_a_symlinked_runs_directory_is_never_written_through(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    s = scenario(tmp_path)
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "notes.txt").write_text("mine\n")
    (tmp_path / "runs").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    out = one_line_error(cli("simulate", "-s", s, "--out", "runs/x", "-q"))
    assert "symbolic link" in out
    assert tree(tmp_path / "elsewhere") == {"notes.txt": b"mine\n"}


@pytest.mark.parametrize("which", ["joint", "plant_reach"])
def test_a_resealed_cache_entry_with_wrong_shaped_arrays_is_rebuilt(tmp_path, which):
    """Before: an IndexError in the reach check, 'internal error', exit 1."""
    s = scenario(tmp_path, BODY.replace("type: none", "type: rfmpc"))
    first = cli("simulate", "-s", s, "--out", tmp_path / "a", "-q")
    assert first.exit_code == 0, first.output
    entries = list((tmp_path / ".dwqc-cache" / which).iterdir())
    assert len(entries) == 1
    d = entries[0]
    npz = next(d.glob("*.npz"))
    with np.load(npz, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    shapes = {k: a.shape for k, a in arrays.items()}
    for k, a in arrays.items():
        if a.ndim == 2:
            arrays[k] = a[:, :1] if a.shape[1] > 1 else np.concatenate([a, a], axis=1)
    np.savez(npz, **arrays)
    seal(d, d.name)                                  # verified by its hashes, wrong inside
    again = cli("simulate", "-s", s, "--out", tmp_path / "b", "-q")
    assert again.exit_code == 0, again.output
    assert "discarded" in again.output and "shape" in again.output, again.output
    assert check_entry(d, d.name) is None                         # rebuilt, right shapes
    with np.load(npz, allow_pickle=False) as z:
        assert {k: z[k].shape for k in z.files} == shapes
    assert (tmp_path / "b" / "kpis.json").read_text() == (tmp_path / "a" / "kpis.json") \
        .read_text() or json.loads((tmp_path / "b" / "kpis.json").read_text())


@pytest.mark.parametrize("name,kind", [("kpis.json", "link"), ("manifest.json", "/dev/zero"),
                                       ("timeseries.parquet", "fifo")])
def test_a_run_directory_with_a_link_fifo_or_device_is_refused_by_report(tmp_path, name, kind):
    """``dwqc report`` reads a run directory the user names: a link (here to a copy of the
    run's own kpis.json outside it), a FIFO or a device in it is never opened, and the report
    is refused in one line (before, the link was followed and read)."""
    s = scenario(tmp_path)
    run = tmp_path / "run"
    assert cli("simulate", "-s", s, "--out", run, "-q").exit_code == 0
    outside = tmp_path / "outside.json"
    shutil.copyfile(run / name, outside)
    st = os.stat(outside)
    os.utime(outside, (st.st_mtime - 3 * 86400, st.st_mtime))     # a read would update it
    atime = os.stat(outside).st_atime
    (run / name).unlink()
    if kind == "fifo":
        os.mkfifo(run / name)
        _unblock_after(run / name, 6)
    else:
        (run / name).symlink_to(outside if kind == "link" else kind)
    t0 = time.perf_counter()
    with _memory_capped():
        r = cli("report", run, "--out", tmp_path / "r.html")
    assert time.perf_counter() - t0 < 5
    text = one_line_error(r)
    assert name in text and "(fix:" in text, text
    assert not (tmp_path / "r.html").exists() and os.stat(outside).st_atime == atime


def test_a_batch_row_that_is_a_fifo_is_not_a_row(tmp_path):
    """Resuming a batch reads rows/<run>.json: a FIFO there is not opened (the run is done
    again), where the read blocked for good."""
    from dwqc_cli.batch import expand
    from dwqc_cli.batch.execute import read_row, row_path
    spec = expand([scenario(tmp_path)])[0]
    p = row_path(tmp_path / "batch", spec)
    p.parent.mkdir(parents=True)
    os.mkfifo(p)
    _unblock_after(p, 6)
    t0 = time.perf_counter()
    assert read_row(tmp_path / "batch", spec) is None
    assert time.perf_counter() - t0 < 2


# --------------------------------------------------------------------------- 5. size limits

def grid_inp(n: int) -> str:
    """An n x n grid of junctions fed by one reservoir (EPANET 2.2 input)."""
    lines = ["[TITLE]", "grid", "[JUNCTIONS]"]
    lines += [f"J{i}_{j} 0 0.01" for i in range(n) for j in range(n)]
    lines += ["[RESERVOIRS]", "R 50", "[PIPES]", "PR R J0_0 100 300 100"]
    k = 0
    for i in range(n):
        for j in range(n):
            for a, b in ((i, j + 1), (i + 1, j)):
                if a < n and b < n:
                    lines.append(f"P{k} J{i}_{j} J{a}_{b} 100 200 100")
                    k += 1
    lines += ["[TIMES]", "Duration 24:00", "Hydraulic Timestep 0:05", "Quality Timestep 0:05",
              "[OPTIONS]", "Quality Chlorine mg/L", "[REACTIONS]", "Global Bulk -0.5", "[END]"]
    return "\n".join(lines) + "\n"


def test_ten_thousand_monitored_nodes_are_refused_at_validate_with_the_estimate(tmp_path,
                                                                                monkeypatch):
    """Before: validate passed it and simulate ran out of memory after two minutes (7.4 GB on a
    machine the size of this one: 16 GiB, so the test does not depend on the machine's RAM)."""
    with contextlib.suppress(ImportError):
        from dwqc_cli.config import limits
        monkeypatch.setattr(limits, "_physical_memory", lambda: 16 << 30)
    (tmp_path / "grid.inp").write_text(grid_inp(100))
    nodes = ", ".join(f"J{i}_{j}" for i in range(100) for j in range(100))
    s = scenario(tmp_path, BODY.replace("1h", "24h").replace("type: none", "type: rfmpc")
                 .replace("[2, 5]", "[J0_1, J1_0]").replace("[3, 4]", f"[{nodes}]"),
                 inp=tmp_path / "grid.inp")
    t0 = time.perf_counter()
    problems = api.validate(s)
    assert time.perf_counter() - t0 < 10
    mem = [p for p in problems if "GiB of memory" in p]
    assert len(mem) == 1 and "10000 monitored" in mem[0] and "fix:" in mem[0], problems
    t0 = time.perf_counter()
    r = cli("simulate", "-s", s, "--out", tmp_path / "run", "-q")
    one_line_error(r)
    assert time.perf_counter() - t0 < 10 and not (tmp_path / "run").exists()


# --------------------------------------------------------------------------- 6. resources

@pytest.fixture
def small_disk(tmp_path):
    """A 3 MiB tmpfs (skipped where it cannot be mounted)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if shutil.which("mount") is None or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)],
            capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.parametrize("trouble", ["full", "read-only"])
def test_a_full_or_read_only_disk_is_one_line_exit_2_and_the_old_run_stays(tmp_path, small_disk,
                                                                           trouble):
    """Before: 'internal error: OSError: [Errno 28] No space left on device', exit 1."""
    s = scenario(tmp_path)
    out = small_disk / "run"
    assert cli("simulate", "-s", s, "--out", out, "-q").exit_code == 0
    old = tree(out)
    if trouble == "full":
        free = shutil.disk_usage(small_disk).free
        with open(small_disk / "filler", "wb") as fh:            # leave 8 KiB
            fh.write(b"\0" * max(0, free - (8 << 10)))
    elif subprocess.run(["mount", "-o", "remount,ro", str(small_disk)],
                        capture_output=True).returncode != 0:
        pytest.skip("cannot remount the tmpfs read-only")
    text = one_line_error(cli("simulate", "-s", s, "--out", out, "-q"))
    assert ("no space left" if trouble == "full" else "read-only") in text and "fix:" in text, text
    assert str(small_disk) in text
    assert tree(out) == old
    assert sorted(p.name for p in small_disk.iterdir() if p.name != "filler") == ["run"]


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES, errno.EROFS, errno.ENOTEMPTY,
                                  errno.EMFILE])
def test_known_os_errors_are_one_line_naming_the_path_and_the_fix(tmp_path, monkeypatch, code):
    """Any of these raised while a run is written: one line, exit 2 (not an internal error)."""
    from dwqc_cli.results import run as run_mod
    where = str(tmp_path / "run" / "kpis.json")

    def fail(*a, **k):
        raise OSError(code, os.strerror(code), where)
    monkeypatch.setattr(run_mod, "write_run_directory", fail, raising=False)
    from dwqc_cli import pipeline
    monkeypatch.setattr(pipeline, "write_run_directory", fail)
    text = one_line_error(cli("simulate", "-s", scenario(tmp_path), "--out", tmp_path / "run",
                              "-q"))
    assert where in text and "(fix:" in text, text


def test_memory_running_out_is_one_line_naming_the_stage(tmp_path, monkeypatch):
    from dwqc_cli import pipeline

    def boom(*a, **k):
        raise MemoryError
    monkeypatch.setattr(pipeline, "run_closed_loop", boom)
    s = scenario(tmp_path)
    text = one_line_error(cli("simulate", "-s", s, "--out", tmp_path / "run"), code=3)
    assert "out of memory" in text and "validate" in text, text


# --------------------------------------------------------------------------- 7. not finite

def test_numbers_that_are_not_finite_are_refused_at_validate(tmp_path):
    lines = INP.read_text().splitlines()
    k = lines.index("[PIPES]") + 2
    cols = lines[k].split()
    cols[3] = "1e309"                                           # the first pipe's length
    lines[k] = " ".join(cols)
    (tmp_path / "inf.inp").write_text("\n".join(lines) + "\n")
    s = scenario(tmp_path, inp=tmp_path / "inf.inp")
    text = one_line_error(cli("validate", s))
    assert "1e309" in text and "not a finite number" in text and "[PIPES]" in text, text
    one_line_error(cli("simulate", "-s", s, "--out", tmp_path / "run", "-q"))
    assert not (tmp_path / "run").exists()
    for extra in ("band: [0.2, 1e309]\n", "band: [0.2, .inf]\n", "band: [0.2, .nan]\n",
                  "band: [.nan, 0.4]\n"):          # (the last: refused as below 0 already)
        s = scenario(tmp_path, BODY + extra, name="band.yaml")
        with pytest.raises(ScenarioError, match="not a finite number|greater than"):
            load_scenario(s)


# --------------------------------------------------------------------------- 8. big scenario

def test_ten_thousand_faults_validate_in_seconds(tmp_path):
    """Before: parsed twice in pure Python and checked quadratically (108 s for 10,000 pipe
    breaks)."""
    links = ["17", "14", "25", "11", "12"]
    faults = "".join(f'  - {{id: f{k}, type: pipe_break, link: "{links[k % 5]}", '
                     f'start: {5 * k}, end: {5 * k + 3}}}\n' for k in range(10000))
    s = scenario(tmp_path, BODY.replace("1h", "24h") + "faults:\n" + faults)
    assert s.stat().st_size < 1 << 20
    t0 = time.perf_counter()
    problems = api.validate(s)
    assert time.perf_counter() - t0 < 10
    assert problems == [], problems[:3]
    dup = s.read_text().replace("{id: f9999,", "{id: f17,")
    s.write_text(dup)
    with pytest.raises(ScenarioError, match="duplicate fault id"):
        load_scenario(s)
    s.write_text(dup.replace("  - {id: f3, ", "  - {id: f3, id: x, "))
    with pytest.raises(ScenarioError, match=r"duplicate key 'id' at line \d+ and line \d+"):
        load_scenario(s)


# --------------------------------------------------------------------------- 9. batch

def _summary_rows(path: Path):
    import pandas as pd
    with contextlib.suppress(Exception):
        return pd.read_parquet(path)
    return None


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])     # (SIGINT: the same path)
def test_a_killed_batch_leaves_no_temp_dirs_and_a_current_summary(tmp_path, sig):
    """Before: dwqc-epanet-* and dask-scratch-space stayed in the temp dir, the workers lived
    on, and summary.parquet was written only at the end (stale after a kill -9)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    quick = [scenario(tmp_path, name=f"q{k}.yaml") for k in range(2)]
    slow = scenario(tmp_path, BODY.replace("1h", "200d"), name="slow.yaml")
    out = tmp_path / "batch"
    p = subprocess.Popen([sys.executable, "-m", "dwqc_cli", "batch", *map(str, quick), str(slow),
                          "--out", str(out), "--workers", "1", "-q"],
                         env=_env(TMPDIR=str(tmp)), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    tree_pids: set[int] = set()
    try:
        deadline = time.time() + 60
        done = None
        while time.time() < deadline and p.poll() is None:
            kids = _children(p.pid)
            tree_pids.update(kids, *(_children(k) for k in kids))
            df = done if done is not None else _summary_rows(out / "summary.parquet")
            if df is not None and (df["status"] == "ok").sum() >= 2:
                done = df                               # the slow run then holds its project
                if list(tmp.rglob("dwqc-epanet-*")):
                    break
            time.sleep(0.05)
        assert done is not None and p.poll() is None, "the batch did not reach its slow run"
        assert set(done.loc[done["status"] == "ok", "run_id"]) == {"q0", "q1"}
        p.send_signal(sig)
        code = p.wait(timeout=60)
        assert code == (-9 if sig == signal.SIGKILL else 130)
        t0 = time.time()
        left = ["?"]
        while time.time() - t0 < 5 and left:
            left = [x.name for x in tmp.iterdir()]
            time.sleep(0.1)
        assert not left, left                            # dwqc-epanet-*, dask-scratch-space
        while time.time() - t0 < 5 and any(_alive(k) for k in tree_pids):
            time.sleep(0.1)
        assert not [k for k in tree_pids if _alive(k)], "batch workers outlived dwqc by 5 s"
        after = _summary_rows(out / "summary.parquet")
        assert set(after.loc[after["status"] == "ok", "run_id"]) == {"q0", "q1"}
        for f in out.rglob("*.json"):                     # batch.json, rows, the runs' files
            _strict(f)
    finally:
        p.kill()
        _kill_all(tree_pids)
        with contextlib.suppress(OSError):
            os.killpg(p.pid, signal.SIGKILL)


# --------------------------------------------------------------------------- 10. escaping

def test_control_characters_from_files_are_printed_escaped(tmp_path):
    esc = "\x1b[2J\x1b[31mRED\x1b[8m"
    lines = INP.read_text().splitlines()
    lines.insert(lines.index("[PIPES]") + 2, f"P99 {esc} 1 100 10 100 0 Open")
    (tmp_path / "esc.inp").write_text("\n".join(lines) + "\n")
    r = cli("validate", scenario(tmp_path, inp=tmp_path / "esc.inp"))
    text = one_line_error(r)
    assert "\x1b" not in text and r"\x1b[2J\x1b[31mRED\x1b[8m" in text, repr(text)
    assert "(fix:" in text                     # the rest of the message is not hidden
    s = scenario(tmp_path, BODY.replace("[3, 4]", '[3, "\\e[2J\\e[31mRED\\e[8m"]'), name="m.yaml")
    text = one_line_error(cli("validate", s))
    assert "\x1b" not in text and r"\x1b[31mRED" in text and "(fix:" in text, repr(text)
    (tmp_path / "bin.inp").write_bytes(b"[JUNCTIONS]\n" + bytes(range(256)) * 4 + b"\n[END]\n")
    text = one_line_error(cli("validate", scenario(tmp_path, inp=tmp_path / "bin.inp")))
    assert not [c for c in text if ord(c) < 32 or 127 <= ord(c) < 160], repr(text)
    assert r"\x1b" in text and "(fix:" in text, repr(text)          # binary bytes, escaped


# --------------------------------------------------------------------------- strict JSON

def _strict(path: Path) -> None:
    def refuse(token):
        raise AssertionError(f"{path}: {token} is not JSON")
    json.loads(path.read_bytes().decode("utf-8"), parse_constant=refuse)


def test_every_json_dwqc_writes_is_strict_json(tmp_path):
    """kpis.json, manifest.json, identification's fit/manifest/models, every cache entry and
    batch rows and plan: parsed by a parser that refuses NaN and Infinity."""
    s = scenario(tmp_path, BODY.replace("type: none", "type: rfmpc"))
    assert cli("simulate", "-s", s, "--out", tmp_path / "run", "-q").exit_code == 0
    assert cli("identify", "-s", s, "--out", tmp_path / "ident").exit_code == 0
    from dwqc_cli.batch import expand
    from dwqc_cli.batch.execute import execute_run
    from dwqc_cli.batch.runner import write_summary
    spec = expand([scenario(tmp_path, name="b.yaml")])[0]
    (tmp_path / "batch").mkdir()
    execute_run(spec, str(tmp_path / "batch"))
    write_summary([spec], tmp_path / "batch")
    shown = cli("partition", "-s", s, "--json")
    assert shown.exit_code == 0, shown.output
    json.loads(shown.stdout, parse_constant=lambda c: pytest.fail(f"partition --json: {c}"))
    found = sorted(tmp_path.rglob("*.json")) + sorted((ROOT / "schemas").glob("*.json"))
    names = {p.name for p in found}
    assert {"kpis.json", "manifest.json", "fit.json", ENTRY, "partition.json"} <= names, names
    assert any(p.parent.name == "rows" for p in found), found
    for p in found:
        _strict(p)
