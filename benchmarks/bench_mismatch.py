"""Plant mismatch: the generated controller against constant dosing when the plant is not the
one the models were identified on.

    python benchmarks/bench_mismatch.py                      # Net3, BWSN_Network_1, ky2; 4 seeds
    python benchmarks/bench_mismatch.py --networks Net3 --seeds 1 2 --demand 0.1 --decay 0.2

Per network: ``dwqc scenario new`` (the sizes of bench_any_network.py, the scenario unchanged),
then for each seed one ``dwqc_cli.run`` with ``uncertainty`` demand +-10 % (redrawn hourly) and
bulk and wall decay +-20 % per pipe (the models stay those of the nominal plant: they are
identified on it); the constant-dosing yardstick is played on the same perturbed plant. Prints
rfmpc and constant dosing in band overall and kg per seed, and whether rfmpc >= constant -
0.002 (issue 24's bar) on every seed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_any_network import SIZES, size_of  # noqa: E402
from bench_sweep import network_inp  # noqa: E402  (any network of the epyt wheel)

BAR = 0.002


def run_network(spec: str, seeds: list[int], demand: float, decay: float, work: Path) -> list:
    """Rows (network, seed, rfmpc / constant in band and kg, wall s) for one network
    (``spec``: NAME or NAME:K:M, :func:`bench_any_network.size_of`)."""
    from dwqc_cli import api
    name, k, m = size_of(spec)
    scen = work / f"{name}_{k}_{m}.yaml"
    api.scenario_new(network_inp(name), k, m, scen, controller="rfmpc", overwrite=True)
    rows = []
    for seed in seeds:
        t0 = time.perf_counter()
        r = api.run(scen, {"uncertainty.demand": demand, "uncertainty.bulk": decay,
                           "uncertainty.wall": decay, "uncertainty.seed": seed})
        kp = r.kpis
        cd = kp.get("constant_dosing") or {}
        rows.append({"network": spec, "seed": seed, "rfmpc": kp["in_band_fraction_overall"],
                     "constant": cd.get("in_band_fraction_overall"),
                     "rfmpc_kg": kp["chlorine_injected_kg"],
                     "constant_kg": cd.get("chlorine_injected_kg"),
                     "fallbacks": len((kp.get("governor") or {}).get("fallbacks") or []),
                     "wall_s": time.perf_counter() - t0})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--networks", nargs="*", default=["Net3", "BWSN_Network_1", "ky2"],
                    metavar="NAME[:K:M]", help=f"networks ({', '.join(SIZES)} at their sizes, "
                    "or any network of the epyt wheel as NAME:K:M)")
    ap.add_argument("--seeds", nargs="*", type=int, default=[1, 2, 3, 4])
    ap.add_argument("--demand", type=float, default=0.1)
    ap.add_argument("--decay", type=float, default=0.2)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="dwqc_mismatch_") as tmp:
        for name in a.networks:
            rows += run_network(name, a.seeds, a.demand, a.decay, Path(tmp))
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    print("| network | seed | rfmpc | constant | rfmpc - constant | rfmpc / constant kg | "
          "governor fallbacks |")
    print("|---|---:|---:|---:|---:|---|---:|")
    ok = True
    for r in rows:
        d = r["rfmpc"] - (r["constant"] if r["constant"] is not None else float("nan"))
        ok &= d >= -BAR
        print(f"| {r['network']} | {r['seed']} | {r['rfmpc']:.3f} | {r['constant']:.3f} | "
              f"{d:+.3f}{'' if d >= -BAR else ' *'} | {r['rfmpc_kg']:.2f} / "
              f"{r['constant_kg']:.2f} | {r['fallbacks']} |")
    print(f"rfmpc >= constant - {BAR} on every seed: {'yes' if ok else 'no (* rows)'}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
