"""`dwqc scenario new --inp NET --boosters K --monitored M --out FILE` — set up any .inp."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional, Tuple

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, err_console, esc, guarded, hydraulics_warning
from dwqc_cli.cli.options import out_option

scenario_app = typer.Typer(help="Create scenarios: `dwqc scenario new --inp NET ...` sets up any .inp.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")


@scenario_app.command("new")
@guarded
def new(
    inp: Path = typer.Option(..., "--inp", help="EPANET .inp network."),
    boosters: int = typer.Option(..., "--boosters", "-k", help="Number of boosters to place."),
    monitored: int = typer.Option(..., "--monitored", "-m", help="Number of monitored nodes."),
    out: Path = out_option("Scenario YAML to write.", ...),
    controller: Literal["rfmpc", "pi", "constant", "none"] = typer.Option(
        "rfmpc", "--controller", help="Controller type written."),
    mode: Optional[Literal["centralized", "decentralized", "distributed"]] = typer.Option(
        None, "--mode", help="rfmpc mode (default: decentralized where the partition's regions "
                             "separate, else centralized)."),
    duration: str = typer.Option("24h", "--duration", help="Simulated time with its unit: "
                                 "'24h', '2d', '90 min', '36:00'."),
    duration_h: Optional[float] = typer.Option(None, "--duration-h", hidden=True,
                                               help="Simulated hours (old name of --duration)."),
    booster_type: Literal["SETPOINT", "FLOWPACED"] = typer.Option(
        "SETPOINT", "--booster-type", help="SETPOINT (the booster holds its outlet at the "
        "set-point when the inflow is below it, as in the thesis) or FLOWPACED (a dose added to "
        "whatever arrives: the network's response is linear in the doses)."),
    band: Tuple[float, float] = typer.Option(
        (0.2, 0.4), "--band", metavar="LOW HIGH", help="The chlorine band LOW HIGH in mg/L that the boosters, "
        "monitored nodes and bounds are chosen for."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file."),
) -> None:
    """Pick boosters (greedy controllability coverage, only where they hold nodes) and
    monitored nodes the boosters can hold (gain and delay), set up real chlorine (the .inp's
    when it is real and within the band, else documented defaults or overridden sources, with
    a warning), measure horizon and warm-up from the delays, start the boosters at the best
    constant dosing, and write a scenario that 'dwqc simulate' runs (every decision a comment)."""
    hours = duration_h if duration_h is not None else _hours(duration)
    gen = api.scenario_new(inp, boosters, monitored, out, controller=controller, mode=mode,
                           duration_h=hours, overwrite=force,
                           booster_type=booster_type.upper(), band=band)
    hydraulics_warning(api.scenario_new_hydraulics(gen))
    console.print(f"boosters: {esc(', '.join(gen.boosters))}", highlight=False)
    console.print(f"monitored: {esc(', '.join(gen.monitored))} ({len(gen.controlled)} held "
                  f"by the boosters)", highlight=False)
    for n, why in gen.not_held.items():
        console.print(f"  not held: {esc(n)}: {esc(why)}", highlight=False)
    if gen.chlorine_added:
        console.print("chlorine: the .inp had none; default decay, sources and initial "
                      "quality added", highlight=False)
    if gen.constant_values:
        console.print("best constant dosing (the boosters' initial values): " + esc(", ".join(
            f"{b} {v:g}" for b, v in gen.constant_values.items())) + " mg/L", highlight=False)
    for w in gen.warnings:
        err_console.print(f"[yellow]warning:[/] {esc(w)}", highlight=False, soft_wrap=True)
    console.print(f"scenario in {esc(out)} ({gen.stages_s['total_s']:.1f} s)", highlight=False)


def _hours(text: str) -> float:
    """``--duration`` in hours; a number without a unit is refused (one line, exit 2)."""
    from dwqc_cli.config.units import parse_seconds
    from dwqc_cli.errors import ScenarioError
    try:
        if text.strip().replace(".", "", 1).isdigit():
            raise ValueError(f"{text!r} has no unit")
        seconds = parse_seconds(text)
    except ValueError as exc:
        fix = ("write a positive time: '24h'" if text.strip().startswith("-")
               else "write it with its unit: '24h', '2d', '90 min'")
        raise ScenarioError(f"cannot read --duration {text!r}: {exc}", field="--duration",
                            fix=fix) from None
    if seconds <= 0:
        raise ScenarioError(f"--duration {text!r} is not positive", field="--duration",
                            fix="write a positive time: '24h'")
    return seconds / 3600.0
