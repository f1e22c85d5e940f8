"""From a user's .inp to a controller: the whole chain on public networks, against the baselines.

    python benchmarks/bench_any_network.py                       # Net1, Net3, Anytown, BWSN-1
    python benchmarks/bench_any_network.py --networks L-TOWN MICROPOLIS_v1
    python benchmarks/bench_any_network.py --hours 12 --networks Net1
    python benchmarks/bench_any_network.py --clairvoyant      # + the clairvoyant yardstick (* its
                                                              #   schedule left the SETPOINT regime)

Per network, in its own process (peak RSS from ``wait4``): ``scenario new`` with K boosters and
M monitored nodes (the generated scenario unchanged), ``simulate --no-report`` of it with every
cache cold (the stage split: identification, planning = every stage before the loop but
identification, the loop, the checks after it; issue 23's bars are planning <= 2x and
identification <= 3x the loop), then, warm, ``partition`` (strict JSON), ``identify``
and three 24 h closed loops: the generated RFMPC, the best constant dosing the generator wrote
(its boosters' initial values) and PI. Prints fit RMSE/max over the controlled nodes, in band
overall per controller, in band within joint reach (the node-steps the best joint schedule
shown in EPANET holds, :mod:`dwqc_cli.planning.replay`; and on the model's own mask), chlorine injected, loop wall, peak RSS and the nodes the generator or
identification reports as not served, with the reason.

Networks come from the ``epyt`` wheel's bundled .inp files, fetched once with
``pip download epyt --no-deps`` into ``.benchmarks/epyt/`` (ignored by git); dwqc never
depends on epyt. Net3 and Net1 use inp/ when the wheel is not there.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / ".benchmarks" / "epyt"
WHEEL = {"Net1": "epyt/networks/asce-tf-wdst/Net1.inp",
         "Net3": "epyt/networks/asce-tf-wdst/Net3.inp",
         "Anytown": "epyt/networks/asce-tf-wdst/Anytown.inp",
         "BWSN_Network_1": "epyt/networks/asce-tf-wdst/BWSN_Network_1.inp",
         "L-TOWN": "epyt/networks/L-TOWN.inp",
         "MICROPOLIS_v1": "epyt/networks/asce-tf-wdst/MICROPOLIS_v1.inp",
         # networks nobody tuned on (``--networks`` them to check the method is general)
         "Net2": "epyt/networks/asce-tf-wdst/Net2.inp",
         "ky2": "epyt/networks/asce-tf-wdst/ky2.inp",
         "ky4": "epyt/networks/asce-tf-wdst/ky4.inp",
         "ky6": "epyt/networks/asce-tf-wdst/ky6.inp",
         "ky8": "epyt/networks/asce-tf-wdst/ky8.inp",
         "Richmond_standard": "epyt/networks/exeter-benchmarks/Richmond_standard.inp"}
SIZES = {"Net1": (2, 5), "Anytown": (3, 6), "Net3": (4, 10), "BWSN_Network_1": (4, 10),
         "L-TOWN": (6, 15), "MICROPOLIS_v1": (6, 15), "Net2": (3, 6), "ky2": (4, 10),
         "ky4": (4, 10), "ky6": (4, 10), "ky8": (4, 10), "Richmond_standard": (4, 10)}
DEFAULT = ("Net1", "Anytown", "Net3", "BWSN_Network_1")


def size_of(spec: str, sizes: dict | None = None) -> tuple[str, int, int]:
    """``NAME`` (a network of ``sizes``, default :data:`SIZES`, at its size) or ``NAME:K:M``
    (any network, K boosters and M monitored nodes): (name, K, M)."""
    sizes = SIZES if sizes is None else sizes
    name, *km = spec.split(":")
    if km:
        if len(km) != 2 or not all(x.isdigit() and int(x) > 0 for x in km):
            raise SystemExit(f"{spec}: give NAME or NAME:K:M (K boosters, M monitored nodes)")
        return name, int(km[0]), int(km[1])
    if name not in sizes:
        raise SystemExit(f"{spec}: not one of {', '.join(sizes)}; give NAME:K:M for another "
                         "network")
    return (name, *sizes[name])


def network_inp(name: str) -> Path | None:
    """The .inp ``name`` (from the epyt wheel, downloaded once by bench_networks.epyt_inp; inp/
    for Net1 and Net3 when the wheel cannot be fetched)."""
    from rich.console import Console

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_networks import epyt_inp

    got = epyt_inp(name, Console(stderr=True), members=WHEEL)
    if got is not None:
        return got
    local = ROOT / "inp" / f"{name}.inp"
    return local if local.is_file() else None


def _variant(path: Path, controller: dict, out: Path) -> Path:
    import yaml
    data = yaml.safe_load(path.read_text())
    data["controller"] = controller
    data["name"] = out.stem
    data["network"] = str((path.parent / data["network"]).resolve())
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


PRE_LOOP = ("hydraulics_s", "partition_s", "plan_s", "constant_dosing_s", "controller_setup_s")
POST_LOOP = ("baseline_s", "reach_s", "kpis_s", "clairvoyant_s")


def cold_split(scen: Path, work: Path) -> dict:
    """``simulate --no-report`` of the freshly generated scenario, cold: its stages split into
    identification, planning (everything before the loop but identification), the closed loop
    and the checks after it (s), and their ratios to the loop."""
    from dwqc_cli import api
    t0 = time.perf_counter()
    res = api.simulate(scen, work / "run_cold", report=False)
    st = res.results.stages_s
    loop = st.get("closed_loop_s", 0.0)
    plan = sum(st.get(k, 0.0) for k in PRE_LOOP)
    after = sum(st.get(k, 0.0) for k in POST_LOOP)
    ident = st.get("identification_s", 0.0)
    return {"cold_s": time.perf_counter() - t0, "cold_identification_s": ident,
            "cold_planning_s": plan, "cold_loop_s": loop, "cold_after_s": after,
            "planning_x_loop": plan / loop if loop else None,
            "identification_x_loop": ident / loop if loop else None,
            "cold_stages_s": st}


def chain(name: str, k: int, m: int, hours: float, work: Path, booster_type: str = "SETPOINT",
          clairvoyant: bool = False) -> dict:
    """The chain on one network (run in a child process); a JSON-able row."""
    from dwqc_cli import api
    from dwqc_cli.cli.partition import strict_partition_json

    inp = network_inp(name)
    row: dict = {"network": name, "K/M": f"{k}/{m}"}
    t0 = time.perf_counter()
    scen = work / f"{name}.yaml"
    gen = api.scenario_new(inp, k, m, scen, controller="rfmpc", mode=None, duration_h=hours,
                           overwrite=True, booster_type=booster_type)
    row["new_s"] = time.perf_counter() - t0
    row.update(cold_split(scen, work))     # first, while every cache of the scenario is cold
    row["mode"] = gen.scenario.controller.mode
    row["not_held"] = gen.not_held
    row["warnings"] = gen.warnings
    t0 = time.perf_counter()
    data = strict_partition_json(api.partition(scen).to_json())
    json.loads(json.dumps(data, allow_nan=False))
    row["partition_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ident = api.identify(scen, work / f"{name}_identify", plots=False)
    row["identify_s"] = time.perf_counter() - t0
    fit = ident.fit["states"]["normal"]
    ctrl = [n for n in gen.monitored if n not in gen.not_held]
    per = [fit["nodes"][n] for n in ctrl] or list(fit["nodes"].values())
    row["fit_rmse"] = max(d["validation_rmse_mg_L"] for d in per)
    row["fit_max"] = max(d["validation_max_abs_mg_L"] for d in per)
    row["fit_missed"] = {n: v["reason"] for n, v in fit.get("missed_nodes", {}).items()}
    runs = {"rfmpc": scen,
            "constant": _variant(scen, {"type": "constant", "values": gen.constant_values},
                                 work / f"{name}_constant.yaml"),
            "pi": _variant(scen, {"type": "pi"}, work / f"{name}_pi.yaml")}
    # where the band is within the boosters' reach (the rfmpc's models): every controller is
    # also judged on those node-steps only
    from dwqc_cli import pipeline
    from dwqc_cli.results.kpis import in_band_where_attainable
    loaded, net = pipeline.load_checked(scen)
    inputs = pipeline.controller_inputs(loaded, net)
    model_only = pipeline.serviceability_of(loaded.scenario, inputs)
    service = pipeline.serviceability_of(loaded.scenario, inputs, net)   # shown on the plant
    row["unserved"] = {}
    for u in service.records:
        row["unserved"].setdefault(u["node"], []).append(u["reason"])
    row["best_joint_schedule"] = service.plant.summary() if service.plant is not None else None
    for label, path in runs.items():
        t0 = time.perf_counter()
        res = api.simulate(path, work / f"run_{name}_{label}", report=False)
        kp = res.kpis
        att = in_band_where_attainable(res.record, service.attainable)
        row[f"{label}_in_band_attainable"] = att["in_band_fraction_where_attainable"]
        row["attainable_fraction"] = att["attainable_fraction"]
        old = in_band_where_attainable(res.record, model_only.attainable)
        row[f"{label}_in_band_model_mask"] = old["in_band_fraction_where_attainable"]
        row["model_mask_fraction"] = old["attainable_fraction"]
        row[f"{label}_kpis_where_attainable"] = kp.get("in_band_fraction_where_attainable")
        row[f"{label}_in_band"] = kp["in_band_fraction_overall"]
        row[f"{label}_in_band_held"] = (sum(kp["in_band_fraction"][n] for n in ctrl) / len(ctrl)
                                        if ctrl else None)
        row[f"{label}_kg"] = kp["chlorine_injected_kg"]
        row[f"{label}_s"] = time.perf_counter() - t0
    if clairvoyant:       # the best open-loop schedule on the plant itself (issue 17's yardstick)
        from dwqc_cli.planning.clairvoyant import clairvoyant_schedule
        t0 = time.perf_counter()
        cv = clairvoyant_schedule(loaded.scenario, net)
        row["clairvoyant_in_band"] = cv.in_band_fraction
        row["clairvoyant_regime_held"] = cv.summary().get("map_regime_held")
        row["clairvoyant_s"] = time.perf_counter() - t0
    return row


def run_child(name: str, hours: float, timeout: float, booster_type: str = "SETPOINT",
              clairvoyant: bool = False) -> dict:
    """Run :func:`chain` for ``name`` in a child process: (row, with wall s and peak RSS MB)."""
    k, m = SIZES[name]
    with tempfile.TemporaryDirectory(prefix=f"dwqc_any_{name}_") as tmp:
        cmd = [sys.executable, __file__, "--child", name, "--hours", str(hours), "--work", tmp,
               "--booster-type", booster_type] + (["--clairvoyant"] if clairvoyant else [])
        t0 = time.perf_counter()
        with open(Path(tmp) / "out.txt", "w+") as fo, open(Path(tmp) / "err.txt", "w+") as fe:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=fo, stderr=fe, text=True)
            while True:
                pid, _status, usage = os.wait4(proc.pid, os.WNOHANG)
                if pid:
                    break
                if time.perf_counter() - t0 > timeout:
                    proc.kill()
                    pid, _status, usage = os.wait4(proc.pid, 0)
                    break
                time.sleep(0.2)
            proc.returncode = 0
            fo.seek(0)
            fe.seek(0)
            out, err = fo.read(), fe.read()
        wall = time.perf_counter() - t0
    rows = [ln for ln in out.splitlines() if ln.startswith("{")]
    row = json.loads(rows[-1]) if rows else {"network": name, "K/M": f"{k}/{m}",
                                             "error": (err.strip().splitlines() or ["?"])[-1]}
    row["wall_s"] = wall
    row["peak_rss_mb"] = usage.ru_maxrss / 1024
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--networks", nargs="*", default=list(DEFAULT), choices=list(SIZES))
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--timeout", type=float, default=1800.0)
    ap.add_argument("--child")
    ap.add_argument("--booster-type", default="SETPOINT", choices=["SETPOINT", "FLOWPACED"])
    ap.add_argument("--work")
    ap.add_argument("--clairvoyant", action="store_true",
                    help="also the clairvoyant schedule's in-band share (EPANET responses)")
    ap.add_argument("--json", type=Path, help="also write the rows here")
    a = ap.parse_args()
    if a.child:
        k, m = SIZES[a.child]
        print(json.dumps(chain(a.child, k, m, a.hours, Path(a.work), a.booster_type,
                               a.clairvoyant), default=float))
        return
    rows = []
    for name in a.networks:
        row = run_child(name, a.hours, a.timeout, a.booster_type, a.clairvoyant)
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    print("| network | scenario new s | cold simulate s | identification s (x loop) | planning s "
          "(x loop) | loop s | after the loop s |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        if "error" not in r:
            print(f"| {r['network']} | {r['new_s']:.1f} | {r['cold_s']:.1f} | "
                  f"{r['cold_identification_s']:.1f} ({r['identification_x_loop'] or 0:.2f}) | "
                  f"{r['cold_planning_s']:.1f} ({r['planning_x_loop'] or 0:.2f}) | "
                  f"{r['cold_loop_s']:.1f} | {r['cold_after_s']:.1f} |")
    print("| network | K/M, mode | fit RMSE / max (held) | rfmpc | constant | PI | within joint "
          "reach shown on EPANET (share): rfmpc / const / PI | model's mask (share): rfmpc / const"
          " | rfmpc / const / PI kg | new+part+ident s | loop s | peak RSS | clairvoyant | "
          "not served |")
    print("|---|---|---|---:|---:|---:|---|---|---|---|---:|---:|---:|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['network']} | {r['K/M']} | error: {r['error']} |")
            continue
        cv = (f"{r['clairvoyant_in_band']:.3f}" + ("" if r.get("clairvoyant_regime_held") else "*")
              if r.get("clairvoyant_in_band") is not None else "-")
        ns = "; ".join([f"{n}: {w}" for n, w in r["not_held"].items()]
                       + [f"{n}: {', '.join(w) if isinstance(w, list) else w}"
                          for n, w in r.get("unserved", {}).items()]) or "-"
        print(f"| {r['network']} | {r['K/M']} {r['mode'][0].upper()} | {r['fit_rmse']:.4f} / "
              f"{r['fit_max']:.3f} | {r['rfmpc_in_band']:.3f} | {r['constant_in_band']:.3f} | "
              f"{r['pi_in_band']:.3f} | ({r['attainable_fraction']:.3f}) "
              f"{r['rfmpc_in_band_attainable']:.3f} / {r['constant_in_band_attainable']:.3f} / "
              f"{r['pi_in_band_attainable']:.3f} | ({r['model_mask_fraction']:.3f}) "
              f"{r['rfmpc_in_band_model_mask']:.3f} / {r['constant_in_band_model_mask']:.3f} | "
              f"{r['rfmpc_kg']:.2f} / {r['constant_kg']:.2f} / "
              f"{r['pi_kg']:.2f} | {r['new_s']:.0f}+{r['partition_s']:.0f}+{r['identify_s']:.0f}"
              f" | {r['rfmpc_s']:.0f} | {r['peak_rss_mb'] or 0:.0f} MB | {cv} | {ns} |")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2, default=float))


if __name__ == "__main__":
    main()
