"""dwqc on a live network, rehearsed: a simulated run's measurements as SCADA files, fed step by
step to the advisor (what `dwqc advise` does each control step), its set-points against the
run's, one step of bad data, and the run's schedule out to a plain EPANET .inp.

    python examples/advise_replay.py [--out DIR] [--hours H]

1. ``simulate`` normal.yaml (short: --hours, 2 h horizons) -> DIR/run/
2. its measurements (chlorine at the monitored nodes and the boosters, every link's flow) as
   one CSV file per control step, clock times from 2025-05-01T00:00 -> DIR/scada/
3. ``Advisor(scenario, DIR/state).step(time, file)`` per step: the same set-points as the run
4. one more step with bad data (a negative reading, one missing, one duplicated): named in the
   audit line, the controller goes on with its model's estimate there
5. ``export``: DIR/run.inp, the run's network with each booster's schedule as a pattern

Everything is written under DIR (default: a new temporary directory, printed at the end).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

import dwqc_cli as dwqc
from dwqc_cli.operation.replay import readings_of_run

ROOT = Path(__file__).resolve().parent.parent
EPOCH = pd.Timestamp("2025-05-01T00:00:00")


def main() -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="directory for everything written")
    ap.add_argument("--hours", type=float, default=2.0, help="simulated hours")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="dwqc-advise-"))
    out.mkdir(parents=True, exist_ok=True)
    scenario = ROOT / "scenarios" / "normal.yaml"
    dur = args.hours * 3600.0
    short = {"time.duration": dur, "evaluation.start": 0.0, "evaluation.end": dur,
             "controller.prediction_horizon": 7200.0, "controller.control_horizon": 7200.0,
             "controller.move_blocking": 6}

    # 1. the run the advisor will rehearse against
    res = dwqc.simulate(scenario, out / "run", overrides=short, report=False)
    print(f"run {res.run_dir.name}: in band {res.kpis['in_band_fraction_overall']:.1%}")

    # 2. its measurements as a SCADA historian would export them, one file per step
    readings = readings_of_run(res.run_dir, epoch=EPOCH)
    scada = out / "scada"
    scada.mkdir(exist_ok=True)
    files = []
    for k, (t, rows) in enumerate(readings.groupby("time_s", sort=True)):
        if t >= dur:
            break
        f = scada / f"{k:04d}.csv"
        rows.drop(columns="time_s").to_csv(f, index=False)
        files.append((EPOCH + pd.Timedelta(seconds=t), f))
    print(f"{len(files)} measurement files in {scada} (time, element, quantity, value, unit)")

    # 3. one advise call per control step (`dwqc advise --scenario ... --state ... --at ...
    #    --measurements FILE`), the state kept in DIR/state
    adv = dwqc.Advisor(scenario, out / "state", overrides=short)
    got = np.array([adv.step(at.isoformat(), f).values for at, f in files])
    diff = np.abs(got - res.record.injection[:len(got)]).max()
    print(f"advisor vs simulation: largest set-point difference {diff:.1e} mg/L over "
          f"{len(got)} steps")

    # 4. the same last step again (idempotent), then a bad file for a fresh state's first step
    again = adv.step(files[-1][0].isoformat(), files[-1][1])
    print(f"repeated call for {files[-1][0]:%H:%M}: same answer {np.array_equal(again.values, got[-1])}")
    bad = pd.read_csv(files[0][1])
    chl = bad.index[bad["quantity"] == "chlorine"]
    bad.loc[chl[0], "value"] = -1.0                       # implausible: negative
    bad = pd.concat([bad.drop(index=chl[1]), bad.iloc[[chl[2]]]])   # one missing, one twice
    bad.to_csv(out / "bad.csv", index=False)
    sp = dwqc.Advisor(scenario, out / "state_bad", overrides=short).step(
        files[0][0].isoformat(), out / "bad.csv")
    print("audit:", sp.audit_line())
    sp.write(out / "setpoints.json")
    print(sp.frame()[["time", "element", "value", "unit", "source"]].to_string(index=False))

    # 5. the run's schedule for the EPANET GUI, WNTR or any toolkit
    inp, notes = dwqc.export(res.run_dir, out / "run.inp")
    print(f"schedule as EPANET patterns in {inp}" + "".join(f"; {n}" for n in notes))
    print(f"everything is in {out}")
    return out


if __name__ == "__main__":
    main()
