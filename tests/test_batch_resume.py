"""`dwqc batch` killed halfway (SIGKILL to its whole process group: client, scheduler, workers)
and re-run finishes only the missing runs; through a real `dask scheduler` + `dask worker` too."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
NORMAL = str(ROOT / "scenarios" / "normal.yaml")
PIPE17 = str(ROOT / "scenarios" / "pipe17_break.yaml")


def dwqc(*args: str) -> list[str]:
    return [str(BIN / "dwqc"), "batch", *args]


def rows(out: Path) -> dict[str, str]:
    d = out / "rows"
    return {p.name: p.read_text() for p in d.glob("*.json")} if d.is_dir() else {}


def wait_gone(pgid: int, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    raise AssertionError(f"process group {pgid} still alive")


def test_killed_batch_resumes_only_missing_runs(tmp_path):
    out = tmp_path / "batch"
    # 2 scenarios x 4 samples = 8 runs; with each run's report a run takes about a second
    args = dwqc(NORMAL, PIPE17, "--grid", "time.duration=12h", "--grid", "evaluation.end=12h",
                "--grid", "controller={type: constant}",
                "--monte-carlo", "4", "--seed", "3", "--workers", "2", "--out", str(out),
                "--report", "--quiet")
    proc = subprocess.Popen(args, cwd=tmp_path, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        end = time.monotonic() + 60
        while len(rows(out)) < 2:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < end, "batch made no progress"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
        wait_gone(proc.pid)
    before = rows(out)
    assert 2 <= len(before) < 8, f"kill came too late: {len(before)} of 8 runs done"
    assert all(json.loads(t)["status"] == "ok" for t in before.values())

    done = subprocess.run([a for a in args if a != "--quiet"], cwd=tmp_path, text=True,
                          capture_output=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    m = re.search(r"8 runs: (\d+) ran \(0 failed\), (\d+) complete before", done.stdout)
    assert m, done.stdout
    assert (int(m.group(1)), int(m.group(2))) == (8 - len(before), len(before))
    after = rows(out)
    assert len(after) == 8
    for name, text in before.items():  # complete runs were not run again
        assert after[name] == text
    df = pd.read_parquet(out / "summary.parquet")
    assert len(df) == 8 and set(df["status"]) == {"ok"}
    assert sorted(df["mc_index"].tolist()) == [0, 0, 1, 1, 2, 2, 3, 3]
    runs = out / "runs"
    assert not [p for p in runs.iterdir() if p.name.startswith(".")], "staging dirs left"
    for run_id in df["run_id"]:
        assert {"manifest.json", "report.html", "kpis.json"} <= {p.name for p in (runs / run_id).iterdir()}


def test_batch_through_a_real_dask_scheduler(tmp_path):
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = []
    try:
        sched = subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                                  "--port", "0", "--no-dashboard", "--scheduler-file",
                                  str(sched_file)], cwd=tmp_path, env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sched)
        end = time.monotonic() + 30
        while not sched_file.is_file():
            assert sched.poll() is None and time.monotonic() < end, "scheduler did not start"
            time.sleep(0.05)
        time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1",
                                   "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard"],
                                  cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        procs.append(worker)
        out = tmp_path / "batch"
        r = subprocess.run(dwqc(NORMAL, PIPE17, "--grid", "time.duration=12h", "--grid",
                                "evaluation.end=12h", "--grid", "controller={type: constant}",
                                "--scheduler", address, "--out", str(out),
                                "--no-report"), cwd=tmp_path, text=True, capture_output=True,
                           timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        df = pd.read_parquet(out / "summary.parquet")
        assert len(df) == 2 and set(df["status"]) == {"ok"}
        # the runs ran in the dask worker's process tree, not in the dwqc process
        tree = {worker.pid} | {c.pid for c in psutil.Process(worker.pid).children(recursive=True)}
        pids = {int(w.rsplit(":", 1)[1]) for w in df["worker"]}
        assert pids <= tree, (pids, tree)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in reversed(procs):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def test_unreachable_scheduler_is_one_line(tmp_path):
    r = subprocess.run(dwqc(NORMAL, "--scheduler", "tcp://127.0.0.1:9", "--out",
                            str(tmp_path / "b")), text=True, capture_output=True, timeout=60)
    assert r.returncode == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in r.stderr
    assert "fix:" in r.stderr
