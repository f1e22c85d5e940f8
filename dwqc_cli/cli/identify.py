"""`dwqc identify` — per-state chlorine models with set-membership parameter bounds."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from dwqc_cli.cli._app import app, console, err_console, esc, guarded


@app.command("identify")
@guarded
def identify(
    scenario: Path = typer.Option(..., "--scenario", "-s", help="Scenario YAML file."),
    out: Optional[Path] = typer.Option(None, "--out", "-o",
                                       help="Write models, fit.json, manifest.json and plots here."),
    experiments: int = typer.Option(
        32, "--experiments", "-n",
        help="Output-estimation experiments per state (plus inflow experiments and a validation run)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the excitation design."),
    uncertainty: bool = typer.Option(False, "--uncertainty/--no-uncertainty",
                                     help="Run each experiment under the scenario's uncertainty."),
    structure: str = typer.Option("kernel", "--structure",
                                  help="'kernel' (partition path kernel) or 'tracking' (fallback)."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Parallel EPANET processes."),
) -> None:
    """Identify the model of every operational state (cached beside the scenario)."""
    from dwqc_cli import api
    from dwqc_cli.errors import DwqcError
    from dwqc_cli.identify.pipeline import Settings
    if structure not in ("kernel", "tracking"):
        raise DwqcError(f"--structure must be 'kernel' or 'tracking', not '{structure}'")
    if experiments < 2:
        raise DwqcError(f"--experiments must be at least 2, not {experiments}")
    settings = Settings(n_experiments=experiments, seed=seed, uncertainty=uncertainty,
                        structure=structure, workers=workers)
    res = api.identify(scenario, out, settings=settings)
    t = Table(title=f"identify {res.scenario} ({'cached' if res.cached else f'{res.wall_s:.1f} s'})")
    for c in ("state", "node", "RMSE mg/L", "max |e| mg/L", "inside bounds", "width mg/L"):
        t.add_column(c, justify="right" if c != "state" else "left")
    for state, f in res.fit["states"].items():
        t.add_row(state, "all", f"{f['validation_rmse_mg_L']:.4f}",
                  f"{f['validation_max_abs_mg_L']:.4f}",
                  f"{f['validation_inside_bounds_fraction']:.3f}",
                  f"{f['mean_interval_width_mg_L']:.4f}", style="bold")
        for node, d in f["nodes"].items():
            t.add_row("", node, f"{d['validation_rmse_mg_L']:.4f}",
                      f"{d['validation_max_abs_mg_L']:.4f}",
                      f"{d['validation_inside_bounds_fraction']:.3f}",
                      f"{d['mean_interval_width_mg_L']:.4f}")
    console.print(t)
    p = Table(title="impact coefficients, hour [10, 11] (sum over the delay set)")
    for c in ("state", "pair", "nominal min", "nominal max", "lower bound", "upper bound"):
        p.add_column(c)
    for state, f in res.fit["states"].items():
        for pair, d in sorted(f["impact_coefficients"].items()):
            if d["nominal_max"] < 0.05:
                continue
            p.add_row(state, pair, f"{d['nominal_min']:.3f}", f"{d['nominal_max']:.3f}",
                      f"{d['lo_min']:.3f}", f"{d['hi_max']:.3f}")
    console.print(p)
    nn = Table(title="node-to-node coefficients, hour [10, 11] (src -> dst, summed over delays)")
    for c in ("state", "pair", "inflow sources", "prior", "nominal mean", "nominal min-max"):
        nn.add_column(c)
    for state, f in res.fit["states"].items():
        for pair, d in sorted(f.get("node_to_node", {}).items()):
            if not d.get("linked"):
                continue
            nn.add_row(state, pair, ", ".join(d["sources"]),
                       f"{d['prior_min']:.3f}-{d['prior_max']:.3f}", f"{d['nominal_mean']:.3f}",
                       f"{d['nominal_min']:.3f}-{d['nominal_max']:.3f}")
    if nn.row_count:
        console.print(nn)
    for f in res.fit["states"].values():
        for w in f.get("warnings", []):
            err_console.print(f"[yellow]warning:[/] {esc(w)}", highlight=False, soft_wrap=True)
    console.print(f"artifacts: {esc(res.directory)}")
