"""Your own controller in dwqc: a rule an operator could write, run on the benchmark plant
through a scenario file and through the library, judged on the same KPIs as RFMPC.

    python examples/my_controller.py [--out DIR] [--hours H]

The rule (:class:`ZoneRule`): each booster watches the monitored nodes it controls (from
dwqc's partition of the network) and, every control step,

* raises its set-point by ``step`` when the lowest reading there is in the bottom
  ``margin`` of the band,
* lowers it by ``step`` when the highest reading is in the top ``margin`` (and none is low),
* else holds it.

A sensor that drops out (NaN) is ignored; a booster whose nodes all read NaN holds. dwqc
clips every answer into the booster's bounds, so the rule needs no limits of its own.

1. the scenario ``DIR/my_rule.yaml`` extends ``scenarios/normal_base.yaml`` with
   ``controller: {type: python, object: "<this file>:ZoneRule", settings: {...}}`` and runs as
   ``dwqc simulate --scenario DIR/my_rule.yaml`` would: DIR/run/ with kpis.json and the report;
2. the same rule as an object: ``dwqc_cli.run("scenarios/normal_base.yaml",
   controller=ZoneRule(step=...))``, in memory;
3. both are compared with the constant dosing that every run carries (kpis.json
   ``constant_dosing``): in band and chlorine.

Everything is written under DIR (default: a new temporary directory, printed at the end).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from pydantic import BaseModel, Field

HERE = Path(__file__).resolve()
ROOT = HERE.parent.parent


class ZoneRule:
    """Dead-band rule per booster on the monitored nodes it controls (see the module).

    Parameters
    ----------
    scenario, network, inputs
        What dwqc builds a ``type: python`` controller with; left out when the object is made
        by hand for ``dwqc_cli.run(..., controller=obj)``, which calls :meth:`setup` itself.
    step
        Set-point change per control step, mg/L.
    margin
        Share of the band at each edge that triggers a move (0.25: the bottom and top quarter).
    """

    label = "zone rule"
    needs = ("partition",)           # inputs.normal.controls: booster -> its monitored nodes

    class Settings(BaseModel):
        """``controller.settings`` of a scenario (checked, errors name the field)."""

        step: float = Field(0.005, gt=0, le=0.1, description="set-point change per step, mg/L")
        margin: float = Field(0.25, gt=0, lt=0.5, description="share of the band at each edge")

    def __init__(self, scenario=None, network=None, inputs=None, *, step: float = 0.005,
                 margin: float = 0.25):
        self.step, self.margin = float(step), float(margin)
        self.drives_boosters = True
        self.stats = {"rule_raises": 0, "rule_lowers": 0}
        if scenario is not None:
            self.setup(scenario, network, inputs)

    def setup(self, scenario, network, inputs) -> None:
        """Read the band, each booster's nodes and the starting set-points from the scenario."""
        mon = scenario.monitored_ids
        lo = np.array([scenario.band_of(n).low for n in mon])
        hi = np.array([scenario.band_of(n).high for n in mon])
        self.low, self.high = lo + self.margin * (hi - lo), hi - self.margin * (hi - lo)
        controls = getattr(getattr(inputs, "normal", None), "controls", None) or {}
        # a booster without nodes of its own (or no partition) watches every monitored node
        self.watch = [[mon.index(n) for n in controls.get(b, []) if n in mon] or list(range(len(mon)))
                      for b in scenario.booster_ids]
        self.u = np.array([b.initial if b.initial is not None else b.u_min
                           for b in scenario.boosters], dtype=float)

    def make_step(self, time_s: float, measurements) -> np.ndarray:
        """One set-point per booster (mg/L, scenario order) from the sensors' readings."""
        y = np.asarray(measurements.chlorine, dtype=float)
        for i, nodes in enumerate(self.watch):
            ok = [j for j in nodes if np.isfinite(y[j])]
            if not ok:
                continue
            if any(y[j] < self.low[j] for j in ok):
                self.u[i] += self.step
                self.stats["rule_raises"] += 1
            elif any(y[j] > self.high[j] for j in ok):
                self.u[i] -= self.step
                self.stats["rule_lowers"] += 1
        return self.u.copy()


def _line(name: str, k: dict) -> str:
    c = k["constant_dosing"]
    return (f"{name:<24} in band {100 * k['in_band_fraction_overall']:6.2f} %  chlorine "
            f"{k['chlorine_injected_kg']:5.2f} kg   (constant dosing "
            f"{100 * c['in_band_fraction_overall']:6.2f} %, {c['chlorine_injected_kg']:5.2f} kg)")


def main() -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="directory for everything written")
    ap.add_argument("--hours", type=float, default=30.0, help="simulated hours")
    ap.add_argument("--step", type=float, default=0.005, help="set-point change per step, mg/L")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="dwqc-my-controller-"))
    out.mkdir(parents=True, exist_ok=True)

    import dwqc_cli as dwqc

    h = f"{args.hours:g}h"
    times = {"time.duration": h, "evaluation.start": f"{min(6.0, args.hours / 2):g}h",
             "evaluation.end": h}
    # 1. the scenario file names the class; dwqc builds it with the scenario and the partition
    base = ROOT / "scenarios" / "normal_base.yaml"
    scenario = out / "my_rule.yaml"
    scenario.write_text(
        f"extends: {base}\nname: my_rule\n"
        f"controller:\n  type: python\n  object: \"{HERE}:ZoneRule\"\n"
        f"  settings: {{step: {args.step:g}, margin: 0.25}}\n")
    res = dwqc.simulate(scenario, out / "run", overrides=times, report=True)
    print(_line("scenario file (run/)", res.kpis))
    print(f"  the rule moved the boosters {res.kpis['solver']['rule_raises']} times up, "
          f"{res.kpis['solver']['rule_lowers']} down; report in {res.run_dir / 'report.html'}")

    # 2. the same rule as an object, in memory
    r = dwqc.run(base, overrides=times, controller=ZoneRule(step=args.step))
    print(_line("dwqc.run(controller=obj)", r.kpis))
    print(f"everything in {out}")
    return res.run_dir


if __name__ == "__main__":
    main()
