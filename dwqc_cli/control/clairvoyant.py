"""``controller: {type: clairvoyant}``: the clairvoyant yardstick played open loop. The schedule
is planned by :mod:`dwqc_cli.planning.clairvoyant` (from the plant's own EPANET responses); this
module only plays it and reports it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.control.base import ControllerOutputs
from dwqc_cli.planning.clairvoyant import ClairvoyantResult, clairvoyant_schedule


@dataclass
class ClairvoyantControl:
    """``controller: {type: clairvoyant}``: plays the clairvoyant schedule open loop (computed
    once, before the run, from the plant's own EPANET responses)."""

    result: ClairvoyantResult
    boosters: tuple = ()
    drives_boosters: bool = True
    stats: dict = field(default_factory=dict)

    def make_step(self, time_s: float, measurements) -> np.ndarray:
        dt = float(self.result.times[1] - self.result.times[0]) if self.result.times.size > 1 else 1.0
        k = int(round(time_s / dt))
        return self.result.schedule[min(k, len(self.result.schedule) - 1)]

    def outputs(self) -> ControllerOutputs:
        import pandas as pd
        r = self.result
        df = pd.DataFrame({"time_s": np.repeat(r.times[:-1], len(r.schedule[0])),
                           "booster": np.tile(list(self.boosters), len(r.schedule)),
                           "value": r.schedule.reshape(-1)})
        return ControllerOutputs(
            tables={"clairvoyant_schedule.parquet": (df, {"units": {"time_s": "s",
                                                                    "value": "mg/L (MASS: mg/min)"}})},
            kpis={"clairvoyant": r.summary(),
                  # the run is the yardstick itself (its closed loop is the replay)
                  "gap_to_clairvoyant": {"clairvoyant_in_band_fraction": r.in_band_fraction,
                                         "in_band_fraction": r.in_band_fraction, "gap": 0.0,
                                         "clairvoyant_chlorine_kg": r.replayed_kg}})


def build_clairvoyant(scenario: Scenario, network, settings) -> ClairvoyantControl:
    """``controller: {type: clairvoyant}`` from its settings."""
    if not scenario.boosters:
        from dwqc_cli.errors import ScenarioError
        raise ScenarioError("the clairvoyant schedule needs boosters to schedule",
                            field="boosters", fix="add boosters, or use controller: none")
    dt = float(scenario.time.control_step)
    res = clairvoyant_schedule(
        scenario, network, block_steps=max(1, int(round(settings.move_every / dt))),
        margin=settings.margin, active_margin=settings.active_margin,
        replay_rounds=settings.replay_rounds)
    return ClairvoyantControl(result=res, boosters=tuple(scenario.booster_ids))


def clairvoyant_gap(scenario, net, kpis: dict) -> dict:
    """kpis.json ``gap_to_clairvoyant``: the in-band share of the clairvoyant schedule of the
    scenario's own plant (:func:`dwqc_cli.planning.clairvoyant.clairvoyant_schedule`, the
    scenario's clairvoyant settings or their defaults), this run's, and the gap between them."""
    from dwqc_cli.config.models import ClairvoyantSettings
    c = scenario.controller
    res = build_clairvoyant(scenario, net, c if isinstance(c, ClairvoyantSettings)
                            else ClairvoyantSettings()).result
    mine = kpis.get("in_band_fraction_overall")
    yard = res.in_band_fraction
    setpoint = [b.node for b in scenario.boosters if b.type == "SETPOINT"]
    return {"clairvoyant_in_band_fraction": yard, "in_band_fraction": mine,
            "gap": None if mine is None else float(yard - mine),
            "clairvoyant_chlorine_kg": res.replayed_kg,
            # SETPOINT outlets are max(set-point, inflow): the schedule is planned on the
            # all-active regime, an approximation a closed loop can beat, not an upper bound
            "upper_bound": not setpoint,
            "note": ("" if not setpoint else
                     f"SETPOINT booster(s) {', '.join(setpoint)}: the clairvoyant schedule is "
                     "planned with every set-point above its inflow, an approximation, not an "
                     "upper bound (a run can beat it)"),
            "clairvoyant": res.summary()}
