"""Bring your own network: set up EPA's Net3 (any .inp works) for chlorine control, look at
its partition, run it in closed loop and read the results back with pandas.

    python examples/own_network.py [--out DIR] [--inp NET.inp] [--hours H] [--boosters K]
                                   [--monitored M]

On Net3 over a day, control matters: the treatment works' chlorine alone (no boosters) keeps
the 10 monitored nodes in the 0.2-0.4 mg/L band about 78 % of the time (the far nodes drop
below it as water ages in the tanks and long mains); four boosters under RFMPC about 97 %.
The best constant dosing of the same boosters gets about as far on this calm day: what the
controller adds over it shows when the day is not calm (faults, demand off the forecast; see
monte_carlo.py and the pipe-17 story). Shorter runs (under ~12 h) judge too little of the
day to show the difference.

1. ``scenario new``: boosters and monitored nodes picked from the controllability analysis
   (chlorine added when the .inp has none) -> DIR/my_network.yaml
2. ``partition``: which booster controls which monitored node, zones, critical pipes
3. ``simulate``: closed loop against EPANET -> DIR/run/ (the CLI's run directory)
4. the run directory read back: timeseries.parquet (tidy), kpis.json, baseline.parquet

Everything is written under DIR (default: a new temporary directory, printed at the end).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import pandas as pd

from dwqc_cli import api
from dwqc_cli.results.tables import read_parquet_metadata

ROOT = Path(__file__).resolve().parent.parent


def main() -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="directory for everything written")
    ap.add_argument("--inp", type=Path, default=ROOT / "inp" / "Net3.inp", help="EPANET network")
    ap.add_argument("--hours", type=float, default=24.0, help="simulated hours")
    ap.add_argument("--boosters", type=int, default=4, help="boosters to place")
    ap.add_argument("--monitored", type=int, default=10, help="monitored nodes to pick")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="dwqc-own-network-"))
    out.mkdir(parents=True, exist_ok=True)

    # 1. a scenario for the network (the same as `dwqc scenario new --inp ... --out ...`)
    path = out / "my_network.yaml"
    gen = api.scenario_new(args.inp, boosters=args.boosters, monitored=args.monitored, out=path,
                           duration_h=args.hours, overwrite=True)
    print(f"scenario {path.name}: boosters {', '.join(gen.boosters)}; monitored "
          f"{', '.join(gen.monitored)}" + (" (chlorine set-up added)" if gen.chlorine_added else ""))

    # 2. the partition of its normal operational state
    normal = api.partition(path).states[0]
    for zone in normal.to_json()["zones"]:
        print(f"  booster {zone['booster']} controls {', '.join(zone['nodes']) or 'no monitored node'}")

    # 3. closed loop against EPANET, written as a run directory
    res = api.simulate(path, out / "run", report=False)
    k = res.kpis
    print(f"in band {100 * k['in_band_fraction_overall']:.1f} % of the evaluation window, "
          f"{k['chlorine_injected_kg']:.2f} kg chlorine injected")

    # 4. the results, read back
    run = res.run_dir
    ts = pd.read_parquet(run / "timeseries.parquet")
    units = read_parquet_metadata(run / "timeseries.parquet")["units"]
    chlorine = (ts[(ts["variable"] == "chlorine_mg_L") & (ts["role"] == "monitored")]
                .pivot(index="time_s", columns="element", values="value"))
    flow = ts[(ts["variable"] == "flow") & (ts["element_type"] == "link")]
    print(f"chlorine at the monitored nodes, mg/L (last step):\n{chlorine.iloc[-1].round(3)}")
    print(f"{flow['element'].nunique()} links' flows in {units['flow']}")
    base = pd.read_parquet(run / "baseline.parquet")
    kept = json.loads((run / "kpis.json").read_text())
    without = read_parquet_metadata(run / "baseline.parquet")["in_band_fraction_overall"]
    const = kept["constant_dosing"]
    print(f"in band over the evaluation window ({len(base)} steps in baseline.parquet):")
    print(f"  without control (the .inp's sources only)   {100 * without:5.1f} %")
    print(f"  best constant dosing of the boosters       {100 * const['in_band_fraction_overall']:5.1f} %"
          f"   {const['chlorine_injected_kg']:.2f} kg")
    print(f"  RFMPC, the generated scenario's controller {100 * kept['in_band_fraction_overall']:5.1f} %"
          f"   {kept['chlorine_injected_kg']:.2f} kg")
    gain = kept["in_band_fraction_overall"] - without
    print(f"control {'matters here' if gain > 0.01 else 'changes little here'}: "
          f"{100 * gain:+.1f} points in band against no control")
    print(f"everything in {out}")
    return run


if __name__ == "__main__":
    main()
