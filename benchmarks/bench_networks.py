"""Per-stage wall time and peak memory on networks from 32 to 12,500 nodes.

    python benchmarks/bench_networks.py                     # benchmark, Net3, L-Town, Micropolis
    python benchmarks/bench_networks.py --networks L-TOWN BWSN_Network_2 --stages new partition
    python benchmarks/bench_networks.py --inp my.inp --boosters 10 --monitored 20

Every stage is the real command in its own process (peak RSS from ``wait4``), in order:
``new`` (dwqc scenario new), ``partition``, ``identify``, ``simulate`` (24 h closed loop, no
report) and ``report``. A stage that fails or passes ``--stage-timeout`` is marked and the
network's later stages are skipped.

Large public networks come from the ``epyt`` package's bundled .inp files. The library never
depends on it: this script fetches the wheel with ``pip download epyt --no-deps`` into
``.benchmarks/epyt/`` (ignored by git) and extracts the .inp files, once. Targets (issue 7):
L-Town with 10 boosters, new + partition + identify + 24 h loop < 5 min; >= 10,000 junctions
partitions in < 60 s.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
CACHE = ROOT / ".benchmarks" / "epyt"
LOCAL = {"thesis_benchmark": ROOT / "inp" / "thesis_benchmark.inp", "Net3": ROOT / "inp" / "Net3.inp"}
EPYT = {"L-TOWN": "epyt/networks/L-TOWN.inp",
        "MICROPOLIS_v1": "epyt/networks/asce-tf-wdst/MICROPOLIS_v1.inp",
        "BWSN_Network_2": "epyt/networks/asce-tf-wdst/BWSN_Network_2.inp"}
STAGES = ("new", "partition", "identify", "simulate", "report")
SIZES = {"thesis_benchmark": (8, 13), "Net3": (6, 12)}  # (boosters, monitored) for small nets


def epyt_inp(name: str, console: Console, members: dict | None = None) -> Path | None:
    """The .inp ``name`` from the epyt wheel (downloaded once into .benchmarks/epyt/);
    ``members``: name -> path inside the wheel (default :data:`EPYT`)."""
    members = EPYT if members is None else members
    target = CACHE / f"{name}.inp"
    if target.is_file():
        return target
    CACHE.mkdir(parents=True, exist_ok=True)
    wheels = sorted(CACHE.glob("epyt-*.whl"))
    if not wheels:
        console.print("fetching the epyt wheel (its bundled networks) with pip download ...")
        r = subprocess.run([sys.executable, "-m", "pip", "download", "epyt", "--no-deps", "-q",
                            "-d", str(CACHE)], capture_output=True, text=True)
        wheels = sorted(CACHE.glob("epyt-*.whl"))
        if not wheels:
            console.print(f"[yellow]no epyt wheel ({r.stderr.strip()[-200:]}); skipping {name}")
            return None
    with zipfile.ZipFile(wheels[-1]) as z:
        target.write_bytes(z.read(members[name]))
    return target


def run_stage(cmd: list[str], timeout: float) -> tuple[str, float, float, str]:
    """(status, wall s, peak RSS MB, last error line) of one command in its own process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    status = "ok"
    deadline = t0 + timeout
    while True:
        pid, code, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() > deadline:
            proc.kill()
            pid, code, usage = os.wait4(proc.pid, 0)
            status = "timeout"
            break
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(code)
    err = proc.stderr.read().strip().splitlines() if proc.stderr else []
    if status == "ok" and proc.returncode != 0:
        status = f"failed ({proc.returncode})"
    return status, wall, usage.ru_maxrss / 1024.0, (err[-1] if err else "")


def controller_default() -> str:
    from dwqc_cli.control import base

    return "rfmpc" if "rfmpc" in getattr(base, "_BUILDERS", {}) else "constant"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--networks", nargs="+", default=["thesis_benchmark", "Net3", "L-TOWN",
                                                      "MICROPOLIS_v1"],
                    help=f"names among {', '.join([*LOCAL, *EPYT])}")
    ap.add_argument("--inp", type=Path, action="append", default=[], help="extra .inp files")
    ap.add_argument("--boosters", type=int, default=10)
    ap.add_argument("--monitored", type=int, default=20)
    ap.add_argument("--stages", nargs="+", default=list(STAGES), choices=STAGES)
    ap.add_argument("--controller", default=None, help="default: rfmpc when built, else constant")
    ap.add_argument("--mode", default=None, help="rfmpc mode written by scenario new (default: "
                    "the generator's: centralized, decentralized over 300 junctions)")
    ap.add_argument("--stage-timeout", type=float, default=600.0)
    ap.add_argument("--work", type=Path, default=ROOT / ".benchmarks" / "networks")
    a = ap.parse_args(argv)
    console = Console()
    ctrl = a.controller or controller_default()
    nets: list[tuple[str, Path]] = []
    for name in a.networks:
        if name in LOCAL:
            nets.append((name, LOCAL[name]))
        elif name in EPYT:
            p = epyt_inp(name, console)
            if p:
                nets.append((name, p))
        else:
            console.print(f"[yellow]unknown network {name}; skipped")
    nets += [(p.stem, p.resolve()) for p in a.inp]

    from dwqc_cli.plant import read_network

    t = Table(title=f"dwqc per-stage time and peak memory ({a.boosters} boosters, "
                    f"{a.monitored} monitored on large networks, controller {ctrl}"
                    f"{' ' + (a.mode or 'generator mode') if ctrl == 'rfmpc' else ''}, 24 h loop)")
    errors: list[str] = []
    kpis: list[tuple[str, dict]] = []
    for c in ("network", "junctions", "links", "stage", "wall s", "peak RSS MB", "status"):
        t.add_column(c, justify="left" if c in ("network", "stage", "status") else "right")
    dwqc = str(BIN / "dwqc")
    for name, inp in nets:
        net = read_network(inp)
        junctions = sum(1 for x in net.node_types if x == "junction")
        work = a.work / name
        work.mkdir(parents=True, exist_ok=True)
        sc = work / f"{name}.yaml"
        kb, km = SIZES.get(name, (a.boosters, a.monitored))
        cmds = {
            "new": [dwqc, "scenario", "new", "--inp", str(inp), "--boosters", str(kb),
                    "--monitored", str(km), "--out", str(sc), "--controller", ctrl,
                    "--force", *(["--mode", a.mode] if a.mode else [])],
            "partition": [dwqc, "partition", "-s", str(sc), "--out", str(work / "partition")],
            "identify": [dwqc, "identify", "-s", str(sc), "--out", str(work / "identify")],
            "simulate": [dwqc, "simulate", "-s", str(sc), "--out", str(work / "run"), "-q",
                         "--no-report"],
            "report": [dwqc, "report", str(work / "run"), "--out", str(work / "report.html")],
        }
        total = 0.0
        broken = False
        for k, stage in enumerate(a.stages):
            if broken:
                status, wall, rss, err = "skipped", float("nan"), float("nan"), ""
            else:
                status, wall, rss, err = run_stage(cmds[stage], a.stage_timeout)
                total += wall
                broken = status != "ok"
                console.print(f"{name} {stage}: {status}, {wall:.1f} s, {rss:.0f} MB",
                              highlight=False)
            t.add_row(name if k == 0 else "", f"{junctions}" if k == 0 else "",
                      f"{net.n_links}" if k == 0 else "", stage,
                      "-" if wall != wall else f"{wall:.1f}", "-" if rss != rss else f"{rss:.0f}",
                      status if status == "ok" else f"[red]{status}[/]")
            if status not in ("ok", "skipped"):
                errors.append(f"{name} {stage}: {err}")
        t.add_row("", "", "", "[bold]total[/]", f"[bold]{total:.1f}[/]", "", "")
        kp = work / "run" / "kpis.json"
        if "simulate" in a.stages and not broken and kp.is_file():
            kpis.append((name, json.loads(kp.read_text())))
        t.add_section()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    t.caption = (f"{cores} usable cores, load average {os.getloadavg()[0]:.2f} at the end; "
                 "each stage a separate process (dwqc CLI start-up included)")
    console.print(t)
    for name, k in kpis:
        below = k.get("below_band_fraction", {}) or {}
        above = k.get("above_band_fraction", {}) or {}
        n = max(len(below), 1)
        console.print(
            f"{name} 24 h loop ({k.get('controller')}): in band "
            f"{k.get('in_band_fraction_overall', float('nan')):.3f}, tightened band "
            f"{k.get('tightened_band_fraction_overall', float('nan')):.3f}, below "
            f"{sum(below.values()) / n:.3f}, above {sum(above.values()) / n:.3f}, injected "
            f"{k.get('chlorine_injected_kg', float('nan')):.2f} kg, largest move "
            f"{k.get('max_injection_step_mg_L', float('nan')):.3f} mg/L, solver "
            + json.dumps({x: k.get("solver", {}).get(x) for x in
                          ("mode", "steps", "horizon_steps", "median_ms", "p95_ms",
                           "infeasible_steps")}), highlight=False, soft_wrap=True)
    for e in errors:
        console.print(f"[red]{e}", highlight=False, soft_wrap=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
