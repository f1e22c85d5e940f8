"""`dwqc identify` — per-state chlorine models with set-membership parameter bounds."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from rich.table import Table

from dwqc_cli.cli._app import app, console, err_console, esc, guarded
from dwqc_cli.cli.options import out_option, scenario_file, scenario_option, workers_option
from dwqc_cli.results.story import natural_sorted


@app.command("identify")
@guarded
def identify(
    scenario: Path = scenario_option(),
    out: Optional[Path] = out_option("Write models, fit.json, manifest.json and plots here."),
    workers: Optional[int] = workers_option("Parallel EPANET processes (default: up to "
                                            "2, the CPU count if fewer)."),
) -> None:
    """Identify the model of every operational state (cached beside the scenario).

    The settings (experiments, seed, structure, uncertainty) are the scenario's
    ``identification`` section, so ``dwqc simulate`` of the same scenario uses these models."""
    from dwqc_cli import api
    scenario = scenario_file(scenario)
    with err_console.status(f"identifying the chlorine models of {esc(scenario)}: EPANET "
                            "experiments per operational state (cached after the first run)",
                            spinner="dots"):
        res = api.identify(scenario, out, workers=workers)
    t = Table(title=f"identify {res.scenario} ({'cached' if res.cached else f'{res.wall_s:.1f} s'})")
    for c in ("state", "node", "RMSE mg/L", "max |e| mg/L", "inside bounds %", "width mg/L"):
        t.add_column(c, justify="right" if c != "state" else "left")
    for state, f in res.fit["states"].items():
        t.add_row(esc(state), "all", f"{f['validation_rmse_mg_L']:.4f}",
                  f"{f['validation_max_abs_mg_L']:.4f}",
                  f"{100 * f['validation_inside_bounds_fraction']:.1f}",
                  f"{f['mean_interval_width_mg_L']:.4f}", style="bold")
        for node, d in natural_sorted(f["nodes"].items()):
            t.add_row("", esc(node), f"{d['validation_rmse_mg_L']:.4f}",
                      f"{d['validation_max_abs_mg_L']:.4f}",
                      f"{100 * d['validation_inside_bounds_fraction']:.1f}",
                      f"{d['mean_interval_width_mg_L']:.4f}")
    tols = {f.get("plant_quality_tolerance_mg_L") for f in res.fit["states"].values()} - {None}
    if tols:
        t.caption = (f"validation on the plant as the scenario defines it: EPANET quality "
                     f"tolerance {max(tols):g} mg/L (water differing by less is merged into one "
                     f"segment; errors of that order are the solver's, docs/identification.md)")
    console.print(t)
    p = Table(title="impact coefficients, hour [10, 11] (booster -> node, summed over the delay "
                    "set; a dimensionless gain: mg/L at the node per mg/L injected)")
    for c in ("state", "pair", "nominal min", "nominal max", "lower bound", "upper bound"):
        p.add_column(c)
    for state, f in res.fit["states"].items():
        for pair, d in natural_sorted(f["impact_coefficients"].items()):
            if d["nominal_max"] < 0.05:
                continue
            p.add_row(esc(state), esc(pair), f"{d['nominal_min']:.3f}", f"{d['nominal_max']:.3f}",
                      f"{d['lo_min']:.3f}", f"{d['hi_max']:.3f}")
    console.print(p)
    nn = Table(title="node-to-node coefficients, hour [10, 11] (src -> dst, summed over delays; "
                     "dimensionless: mg/L at dst per mg/L at src)")
    for c in ("state", "pair", "inflow sources", "prior", "nominal mean", "nominal min-max"):
        nn.add_column(c)
    for state, f in res.fit["states"].items():
        for pair, d in natural_sorted(f.get("node_to_node", {}).items()):
            if not d.get("linked"):
                continue
            nn.add_row(esc(state), esc(pair), esc(", ".join(d["sources"])),
                       f"{d['prior_min']:.3f}-{d['prior_max']:.3f}", f"{d['nominal_mean']:.3f}",
                       f"{d['nominal_min']:.3f}-{d['nominal_max']:.3f}")
    if nn.row_count:
        console.print(nn)
    for f in res.fit["states"].values():
        for w in f.get("warnings", []):
            err_console.print(f"[yellow]warning:[/] {esc(w)}", highlight=False, soft_wrap=True)
    console.print(f"artifacts: {esc(res.directory)}")
