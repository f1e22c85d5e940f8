"""The uncontrolled baseline of a scenario: the same plant without a controller.

The boosters are left to the .inp's own sources (controller ``none``), while everything else
the scenario sets on the plant stays: duration and control step, chlorine set-up (``quality``),
uncertainty and every fault. It costs one plain EPANET run (stepped at the control step) and
answers "what would the network have done without dwqc?" for the report's headline.
"""

from __future__ import annotations

from dwqc_cli.config.models import Scenario
from dwqc_cli.control.base import NoControl
from dwqc_cli.planning.values import initial_values
from dwqc_cli.plant import Network
from dwqc_cli.simulate.loop import RunRecord, run_closed_loop


def run_uncontrolled(scenario: Scenario, network: Network,
                     safety_zone: dict[str, float] | None = None) -> RunRecord:
    """Run ``scenario``'s plant with no controller (the .inp's sources act as they are).

    The record keeps ``scenario`` as given (its bands, safety zone and evaluation window are
    those of the controlled run, so KPIs computed from it compare like with like)."""
    return run_closed_loop(scenario, network, NoControl(), safety_zone=safety_zone)


def run_constant_dosing(scenario: Scenario, network: Network,
                        safety_zone: dict[str, float] | None = None) -> RunRecord:
    """Run ``scenario``'s plant with every booster held at its initial value (mg/L): the
    constant dosing a controller has to beat (``dwqc scenario new`` writes the best constant
    dosing there; the thesis benchmark's boosters start at 0.3 mg/L). Same plant, bands and
    window as the controlled run; one EPANET run, shared with the plan's and the reach check's
    replay of the same values on the same plant
    (:func:`dwqc_cli.plant.responses.run_schedule` with ``full``)."""
    import time

    import numpy as np

    from dwqc_cli.control.safety import resolve_safety_zone
    from dwqc_cli.plant.responses import run_schedule
    t0 = time.perf_counter()
    run = run_schedule(scenario, network, initial_values(scenario, network)[None, :], full=True)
    f = run.full
    inj = np.vstack([run.applied, run.applied[-1:] if len(run.applied) else
                     initial_values(scenario, network)[None, :]])
    zone = {**resolve_safety_zone(scenario, None, network)[0], **(safety_zone or {})}
    rec = RunRecord(scenario=scenario, network=network, times=run.times, chlorine=run.chlorine,
                    chlorine_measured=f.measured, injection=inj, node_quality=f.quality,
                    quality_nodes=f.quality_nodes, flow=f.flow, pressure=f.pressure,
                    injected_kg=run.mass_kg, fault_events=list(f.events),
                    warnings=list(f.warnings), step_seconds=np.zeros(len(run.applied)),
                    safety_zone=zone)
    rec.wall_s = time.perf_counter() - t0
    return rec
