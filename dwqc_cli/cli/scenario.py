"""`dwqc scenario new --inp NET --boosters K --monitored M --out FILE` — set up any .inp."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Tuple

import typer

from dwqc_cli import api
from dwqc_cli.cli._app import app, console, err_console, esc, guarded, hydraulics_warning

scenario_app = typer.Typer(help="Create scenarios: `dwqc scenario new --inp NET ...` sets up any .inp.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")


@scenario_app.command("new")
@guarded
def new(
    inp: Path = typer.Option(..., "--inp", help="EPANET .inp network."),
    boosters: int = typer.Option(..., "--boosters", "-k", help="Number of boosters to place."),
    monitored: int = typer.Option(..., "--monitored", "-m", help="Number of monitored nodes."),
    out: Path = typer.Option(..., "--out", "-o", help="Scenario YAML to write."),
    controller: str = typer.Option("rfmpc", "--controller",
                                   help="Controller type written: rfmpc (distributed), pi, "
                                        "constant or none."),
    mode: Optional[str] = typer.Option(
        None, "--mode", help="rfmpc mode: centralized, decentralized or distributed (default: "
                             "decentralized where the partition's regions separate, else "
                             "centralized)."),
    duration_h: float = typer.Option(24.0, "--duration-h", help="Simulated hours."),
    booster_type: str = typer.Option(
        "SETPOINT", "--booster-type", help="SETPOINT (the booster holds its outlet at the "
        "set-point when the inflow is below it, as in the thesis) or FLOWPACED (a dose added to "
        "whatever arrives: the network's response is linear in the doses)."),
    band: Tuple[float, float] = typer.Option(
        (0.2, 0.4), "--band", help="The chlorine band LOW HIGH in mg/L that the boosters, "
        "monitored nodes and bounds are chosen for."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file."),
) -> None:
    """Pick boosters (greedy controllability coverage, only where they hold nodes) and
    monitored nodes the boosters can hold (gain and delay), set up real chlorine (the .inp's
    when it is real and within the band, else documented defaults or overridden sources, with
    a warning), measure horizon and warm-up from the delays, start the boosters at the best
    constant dosing, and write a scenario that 'dwqc simulate' runs (every decision a comment)."""
    gen = api.scenario_new(inp, boosters, monitored, out, controller=controller, mode=mode,
                           duration_h=duration_h, overwrite=force,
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
