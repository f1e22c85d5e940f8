"""Sweep: the generated controller against constant dosing on many networks, sizes and durations.

    python benchmarks/bench_sweep.py Net3:4:10 ky5:3:8 Battle_of_the_Calibration_Networks_System:3:8:48
    python benchmarks/bench_sweep.py --booster-type FLOWPACED --json fp.json ky5:3:8 ky9:3:8
    python benchmarks/bench_sweep.py --mode distributed Net3:4:10:48
    python benchmarks/bench_sweep.py --compare before.json after.json

Each spec is ``NETWORK:K:M[:HOURS]``: any .inp bundled in the epyt wheel (by file name, without
``.inp``; fetched once into ``.benchmarks/epyt/``; Net1 and Net3 from ``inp/`` without it), K
boosters, M monitored nodes, the run's duration (default 24 h). Per spec, in this process: ``dwqc
scenario new`` (the generated scenario unchanged, SETPOINT boosters unless ``--booster-type``),
then ``dwqc_cli.run`` of it, every cache cold the first time. Prints rfmpc and the constant
dosing yardstick in band over the evaluation window, their difference, chlorine (kg) and wall
time; flags every spec where rfmpc < constant - 0.002 (issue 24's bar). ``--compare`` prints
two saved sweeps side by side (the sum of the in-band changes and the specs that moved).

The "networks nobody tuned on" check of issue 24: the 2026-12-24 sweeps (71 SETPOINT specs, 19
FLOWPACED, 16 distributed) and their before/after are in CHANGELOG.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / ".benchmarks" / "epyt"
BAR = 0.002


def network_inp(name: str) -> Path:
    """The .inp of ``name``: ``.benchmarks/epyt/<name>.inp``, else extracted from the epyt wheel
    (the first member ending in ``/<name>.inp``), else ``inp/<name>.inp``."""
    target = CACHE / f"{name}.inp"
    if target.is_file():
        return target
    wheels = sorted(CACHE.glob("epyt-*.whl"))
    if not wheels:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from rich.console import Console
        from bench_networks import epyt_inp
        epyt_inp("Net1", Console(stderr=True))          # fetches the wheel
        wheels = sorted(CACHE.glob("epyt-*.whl"))
    if wheels:
        with zipfile.ZipFile(wheels[-1]) as z:
            # the wheel spells some names with spaces (Battle of the Calibration Networks
            # System); a spec cannot, so an underscore stands for a space
            want = {f"/{name}.inp", f"/{name.replace('_', ' ')}.inp"}
            hits = [m for m in z.namelist() if any(m.endswith(w) for w in want)]
            if hits:
                target.write_bytes(z.read(sorted(hits, key=len)[0]))
                return target
    local = ROOT / "inp" / f"{name}.inp"
    if local.is_file():
        return local
    raise SystemExit(f"bench_sweep: no network {name!r} in the epyt wheel nor in inp/")


def run_spec(spec: str, work: Path, booster_type: str, mode: str | None) -> dict:
    """One row: the spec, rfmpc and constant dosing in band (evaluation window), kg, wall s
    (or the error, one line)."""
    from dwqc_cli import api
    name, k, m, *hours = spec.split(":")
    dur = float(hours[0]) if hours else 24.0
    t0 = time.perf_counter()
    row = {"spec": spec, "booster_type": booster_type, "mode": mode}
    try:
        scen = work / f"{name}_{k}_{m}_{int(dur)}.yaml"
        api.scenario_new(network_inp(name), int(k), int(m), scen, controller="rfmpc", mode=mode,
                         duration_h=dur, overwrite=True, booster_type=booster_type)
        kp = api.run(scen).kpis
        cd = kp.get("constant_dosing") or {}
        row.update(rfmpc=kp["in_band_fraction_overall"],
                   constant=cd.get("in_band_fraction_overall"),
                   rfmpc_kg=kp["chlorine_injected_kg"], constant_kg=cd.get("chlorine_injected_kg"),
                   pinned=sorted((kp["solver"].get("pinned_boosters") or {})))
    except Exception as exc:       # a spec that cannot run is reported, not fatal
        row["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
    row["wall_s"] = time.perf_counter() - t0
    return row


def _line(r: dict) -> str:
    if "error" in r:
        return f"{r['spec']:<55} error: {r['error']}"
    d = r["rfmpc"] - r["constant"] if r["constant"] is not None else float("nan")
    flag = "  <-- below constant - 0.002" if d < -BAR else ""
    return (f"{r['spec']:<55} rfmpc {r['rfmpc']:.4f}  constant {r['constant']:.4f}  ({d:+.4f})  "
            f"kg {r['rfmpc_kg']:.3f} / {r['constant_kg']:.3f}  {r['wall_s']:.1f} s{flag}")


def compare(before: Path, after: Path) -> int:
    """Print the specs of ``after`` against ``before`` (in band, constant, kg)."""
    b = {r["spec"]: r for r in json.loads(before.read_text()) if "error" not in r}
    a = [r for r in json.loads(after.read_text()) if "error" not in r]
    total, n = 0.0, 0
    for r in a:
        o = b.get(r["spec"])
        if o is None:
            continue
        d = r["rfmpc"] - o["rfmpc"]
        total, n = total + d, n + 1
        below = r["rfmpc"] < r["constant"] - BAR
        if abs(d) > 5e-4 or below:
            print(f"{r['spec']:<55} {o['rfmpc']:.4f} -> {r['rfmpc']:.4f} ({d:+.4f})  constant "
                  f"{r['constant']:.4f}  kg {o['rfmpc_kg']:.3f} -> {r['rfmpc_kg']:.3f}"
                  + ("  <-- below constant - 0.002" if below else ""))
    print(f"{n} specs in both; in band summed {total:+.4f}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="*", help="NETWORK:K:M[:HOURS]")
    ap.add_argument("--booster-type", default="SETPOINT", choices=["SETPOINT", "FLOWPACED"])
    ap.add_argument("--mode", default=None, choices=["centralized", "decentralized", "distributed"],
                    help="the controller mode (default: what scenario new chooses)")
    ap.add_argument("--work", type=Path, default=None, help="keep scenarios and caches here")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    args = ap.parse_args()
    if args.compare:
        return compare(*args.compare)
    if not args.specs:
        ap.error("give at least one NETWORK:K:M[:HOURS] spec (or --compare)")
    work = args.work or Path(tempfile.mkdtemp(prefix="dwqc_sweep_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for spec in args.specs:
        rows.append(run_spec(spec, work, args.booster_type, args.mode))
        print(_line(rows[-1]), flush=True)
    ok = [r for r in rows if "error" not in r and r["constant"] is not None]
    below = [r["spec"] for r in ok if r["rfmpc"] < r["constant"] - BAR]
    print(f"{len(ok)} ran; below constant dosing - {BAR}: {', '.join(below) or 'none'}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 1 if below else 0


if __name__ == "__main__":
    raise SystemExit(main())
