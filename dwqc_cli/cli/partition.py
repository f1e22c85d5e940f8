"""`dwqc partition --scenario FILE` — flow-path analysis and partitioning per operational state."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from rich.table import Table

from dwqc_cli.cli._app import app, console, err_console, esc, guarded
from dwqc_cli.cli.options import out_option, scenario_file, scenario_option


def _finite(obj, path: str, notes: list[str]):
    """``obj`` with every NaN/Infinity replaced by None (strict JSON), each replacement noted."""
    if isinstance(obj, float) and not math.isfinite(obj):
        notes.append(f"{path}: {obj!r} (no finite value) written as null")
        return None
    if isinstance(obj, dict):
        return {k: _finite(v, f"{path}.{k}", notes) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, f"{path}[{i}]", notes) for i, v in enumerate(obj)]
    return obj


def strict_partition_json(data: dict) -> dict:
    """The partition's JSON made strict: no NaN/Infinity (null, with the reason under each
    state's ``nulls``), and every booster -> node pair listed under ``controls`` carrying a
    ``delay_min`` and an ``impact`` entry (null with the reason in ``missing`` when the
    partition recorded none for that pair)."""
    out = dict(data)
    states = []
    for st in data.get("states", []):
        notes: list[str] = []
        st = _finite(st, st.get("name", "state"), notes)
        for b, info in (st.get("boosters") or {}).items():
            missing = {}
            for n in info.get("controls", []):
                for key in ("delay_min", "impact"):
                    v = info.setdefault(key, {})
                    if v.get(n) is None:
                        v[n] = None
                        missing.setdefault(n, []).append(key)
            if missing:
                info["missing"] = {n: f"{' and '.join(k)} not recorded for a listed pair (no "
                                      f"arrival above the delay threshold in the window)"
                                   for n, k in missing.items()}
        st["nulls"] = notes[:50]
        states.append(st)
    if "states" in data:
        out["states"] = states
    out = _finite(out, "partition", [])
    json.dumps(out, allow_nan=False)            # raises if anything non-finite is left
    return out


def state_table(sp) -> Table:
    title = f"state [bold]{esc(sp.name)}[/]" + (f" — faults {esc(', '.join(sp.active_faults))}"
                                                if sp.active_faults else " — no faults")
    t = Table(title=title)
    t.add_column("booster")
    t.add_column("controls")
    t.add_column("delay (min)", justify="right")
    t.add_column("impact", justify="right")
    t.add_column("zone state")
    for b, nodes in sp.controls.items():
        if nodes:
            d = [sp.delay_min[b][n] for n in nodes if n in sp.delay_min[b]]
            im = [sp.impact[b][n] for n in nodes if n in sp.impact[b]]
            drange = f"{min(x[0] for x in d):g}-{max(x[1] for x in d):g}" if d else "-"
            irange = f"{min(x[0] for x in im):.3f}-{max(x[1] for x in im):.3f}" if im else "-"
        else:
            drange = irange = "-"
        zs = sp.zone_state.get(b, "")
        style = {"normal": "green", "disturbed": "yellow", "emergency": "bold red"}.get(zs, "")
        t.add_row(esc(b), esc(", ".join(nodes)) or "[dim]none[/]", drange, irange,
                  f"[{style}]{zs}[/]" if style else zs)
    crit = ", ".join(f"{c['link']} (for {', '.join(c['boosters'])}"
                     + (", faulted)" if c.get("faulted") else ")") for c in sp.critical_pipes)
    t.caption = esc(f"uncontrolled: {', '.join(sp.uncontrolled) or 'none'} · critical pipes: "
                    f"{crit or 'none'} · regions: "
                    + "; ".join("{" + ", ".join(r) + "}" for r in sp.regions))
    return t


@app.command("partition")
@guarded
def partition(
    scenario: Path = scenario_option(),
    as_json: bool = typer.Option(False, "--json", help="Print the partition as JSON."),
    out: Path | None = out_option("Write partition.json and network maps (PNG, SVG) here."),
    select: int | None = typer.Option(None, "--select-boosters", min=1, metavar="K",
                                      help="Propose K booster locations (greedy coverage)."),
) -> None:
    """Which booster controls which monitored node, with delays and impacts, for every
    operational state the scenario implies (normal, each fault, overlapping faults)."""
    from dwqc_cli import api
    scenario = scenario_file(scenario)
    if out is not None:          # before any work: a new, empty or dwqc's own directory
        from dwqc_cli.io.outputs import (PARTITION_MARKER, RUN_MARKER, check_output_target,
                                          is_dwqc_partition)
        check_output_target(out, field="--out", owned=is_dwqc_partition,
                            marker=PARTITION_MARKER, what="partition")
    if as_json:
        result = api.partition(scenario, select_boosters=select)
    else:
        with err_console.status(f"partitioning {scenario} (hydraulics, flow paths, zones) ..."):
            result = api.partition(scenario, select_boosters=select)
    data = strict_partition_json(result.to_json())
    if out is not None:
        from dwqc_cli.partition.plot import write_maps
        from dwqc_cli.partition.zones import faulted_links
        out.mkdir(parents=True, exist_ok=True)
        from dwqc_cli.results.rundir import atomic_write_text
        if not (out / RUN_MARKER).is_file():      # (a run directory keeps its own marker)
            atomic_write_text(out / PARTITION_MARKER, "dwqc partition --out\n")
        atomic_write_text(out / "partition.json", json.dumps(data, indent=2, allow_nan=False) + "\n")
        by_name = {s.name: s for s in result.states}
        from dwqc_cli.hydraulics import operational_states
        lost = {st.name: faulted_links(st) for st in operational_states(
            api.load(scenario).scenario, result.network)}
        write_maps(result.network, [s for s in result.states if not s.error],
                   lambda sp: lost.get(sp.name, set()), out)
        del by_name
    if as_json:
        typer.echo(json.dumps(data, indent=2, allow_nan=False))
        return
    if result.proposed_boosters:
        console.print(f"proposed boosters: [bold]{esc(', '.join(result.proposed_boosters))}[/]")
    for sp in result.states:
        if sp.error:
            err_console.print(f"[bold red]state {esc(sp.name)}:[/] {esc(sp.error)}", highlight=False,
                              soft_wrap=True)
            continue
        console.print(state_table(sp))
        for w in sp.warnings[:3]:
            err_console.print(f"[yellow]warning:[/] {esc(w)}", highlight=False, soft_wrap=True)
    if out is not None:
        console.print(f"partition written to {esc(out)}", highlight=False)
