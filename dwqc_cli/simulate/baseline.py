"""The uncontrolled baseline of a scenario: the same plant without a controller.

The boosters are left to the .inp's own sources (controller ``none``), while everything else
the scenario sets on the plant stays: duration and control step, chlorine set-up (``quality``),
uncertainty and every fault. It costs one plain EPANET run (stepped at the control step) and
answers "what would the network have done without dwqc?" for the report's headline.
"""

from __future__ import annotations

from dwqc_cli.config.models import Scenario
from dwqc_cli.control.base import ConstantControl, NoControl, initial_values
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
    window as the controlled run; one EPANET run."""
    return run_closed_loop(scenario, network, ConstantControl(initial_values(scenario, network)),
                           safety_zone=safety_zone)
