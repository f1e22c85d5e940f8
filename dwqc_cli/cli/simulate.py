"""`dwqc simulate --scenario FILE` — the closed loop against EPANET."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from pathlib import Path

import typer
from rich.progress import (BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn,
                           TimeRemainingColumn)
from rich.table import Table

import dwqc_cli
from dwqc_cli import api
from dwqc_cli.results.kpis import safety_zone_text
from dwqc_cli.io.oserrors import note_stage
from dwqc_cli.cli._app import app, console, err_console, esc, guarded, hydraulics_warning
from dwqc_cli.cli.options import (out_option, quiet_option, report_option, scenario_file,
                                  scenario_option)



def kpi_table(kpis: dict) -> Table:
    """The KPIs of a run: shares of the evaluation window in %, chlorine in mg/L."""
    from dwqc_cli.results.story import clock, duration_text, percent
    win = kpis["evaluation_window_h"]
    t = Table(title=f"{esc(kpis['scenario'])} — controller {kpis['controller']}, evaluation "
                    f"window {clock(win[0])} – {clock(win[1], end=True)} "
                    f"({duration_text(win[1] - win[0])})")
    t.add_column("monitored node")
    t.add_column("band mg/L")
    t.add_column("in band", justify="right")
    t.add_column("below band", justify="right")
    t.add_column("above band", justify="right")
    t.add_column("min..max mg/L", justify="right")
    for n, share in kpis["in_band_fraction"].items():
        lo, hi = kpis["band_mg_L"][n]
        c = kpis["chlorine_mg_L"][n]
        style = "green" if share >= 0.99 else ("yellow" if share >= 0.9 else "red")
        t.add_row(esc(n), f"{lo:g}-{hi:g}", f"[{style}]{percent(share)}[/]",
                  percent(kpis["below_band_fraction"][n]), percent(kpis["above_band_fraction"][n]),
                  f"{c['min']:.3f}..{c['max']:.3f}")
    overall = kpis["in_band_fraction_overall"]
    t.add_section()
    t.add_row("[bold]overall[/]", "", f"[bold]{percent(overall)}[/]", "", "", "")
    cd = kpis.get("constant_dosing")
    if isinstance(cd, dict) and cd.get("in_band_fraction_overall") is not None:
        t.add_row("[dim]constant[/]", "[dim]initial[/]",
                  f"[dim]{percent(cd['in_band_fraction_overall'])}[/]", "", "", "")
    t.caption = ((f"constant: every booster held at its initial value (constant dosing, "
                  f"{cd['chlorine_injected_kg']:.2f} kg) · " if isinstance(cd, dict)
                  and cd.get("chlorine_injected_kg") is not None else "")
                 + f"tightened band ({safety_zone_text(kpis['safety_zone_mg_L'])}) held "
                 f"{percent(kpis['tightened_band_fraction_overall'])} · chlorine injected "
                 f"{kpis['chlorine_injected_kg']:.2f} kg · largest injection step "
                 f"{kpis.get('max_injection_step_in_window_mg_L', kpis['max_injection_step_mg_L']):.3f} mg/L "
                 f"in the window ({kpis['max_injection_step_mg_L']:.3f} mg/L with start-up)")
    gap = kpis.get("gap_to_clairvoyant")
    if gap:
        t.caption += (f" · clairvoyant schedule of this plant {percent(gap['clairvoyant_in_band_fraction'])}"
                      f" in band, {gap['clairvoyant_chlorine_kg']:.2f} kg (gap "
                      f"{percent(gap['gap'])}"
                      + ("" if gap.get("upper_bound", True) else
                         "; SETPOINT boosters: an approximation, not an upper bound") + ")")
    s = kpis["solver"]
    if s.get("steps"):
        t.caption += (f" · controller step median {s['controller_step_median_ms']:.1f} ms, p95 "
                      f"{s['controller_step_p95_ms']:.1f} ms (of which QP solves median "
                      f"{s['median_ms']:.2f} ms each), "
                      f"tightened band relaxed somewhere in the plan at {s['infeasible_steps']} "
                      f"control steps")
    if s.get("cooperation_iterations_median") is not None:
        t.caption += (f" · cooperation: median {s['cooperation_iterations_median']:g} sweep(s), "
                      f"max {s.get('cooperation_iterations_max')}")
        r = s.get("cost_ratio_vs_centralized")
        if r:
            t.caption += (f"; cost within 1 % of the centralised QP at "
                          f"{percent(r['share_within_1pct'])} of steps (median ratio "
                          f"{r['median']:.4f})")
    return t


def state_table(kpis: dict) -> Table | None:
    """Fault timeline of a run (clock time): each fault on/off, when the fault management unit
    assessed it, per zone the state change, switching mode and engage time (zones with the
    same change grouped), and the nodes no booster could serve."""
    from dwqc_cli.results.story import clock, timeline
    rows = timeline(kpis)
    if not rows:
        return None
    t = Table(title="faults and operational states")
    t.add_column("time")
    t.add_column("event")
    for h, text in rows:
        t.add_row(clock(h), esc(text))
    return t


@contextmanager
def _ticking(bar: Progress, quiet: bool):
    """Redraw ``bar`` ten times a second from a daemon thread named
    :data:`dwqc_cli.api.PROGRESS_THREAD` while the block runs."""
    stop = threading.Event()

    def tick() -> None:
        while not stop.wait(0.1):
            bar.refresh()

    t = None if quiet else threading.Thread(target=tick, name=api.PROGRESS_THREAD, daemon=True)
    if t is not None:
        t.start()
    try:
        yield
    finally:
        stop.set()
        if t is not None:
            t.join()


def _spans_text(hours, end_h: float | None = None) -> str:
    """[[from_h, to_h], ...] as clock times (ends capped at ``end_h``, the evaluation window's
    end), at most three, then how many more."""
    from dwqc_cli.results.story import clock
    cap = float("inf") if end_h is None else float(end_h)
    spans = [f"{clock(a)}–{clock(min(b, cap), end=True)}" for a, b in (hours or [])]
    return (", ".join(spans[:3]) + (f" +{len(spans) - 3} more" if len(spans) > 3 else "")
            if spans else "whole window")


def unserved_table(kpis: dict) -> Table | None:
    """The monitored nodes the boosters cannot serve in the normal state (kpis.json
    ``unserved_nodes``): why, when and for what share of the evaluation window — one row each,
    the full sentence with the numbers stays in kpis.json and the report."""
    from dwqc_cli.results.story import percent
    rows = [u for u in kpis.get("unserved_nodes") or [] if u.get("kind") == "normal_state"]
    if not rows:
        return None
    t = Table(title="what the boosters cannot serve (normal state)",
              caption="each row's reason with its numbers: kpis.json unserved_nodes, report.html")
    for c in ("node", "why", "when", "share of window"):
        t.add_column(c, justify="right" if c == "share of window" else "left")
    win = kpis.get("evaluation_window_h") or [None, None]
    for u in rows:
        share = u.get("share_of_window")
        when = (_spans_text(u.get("hours"), win[-1]) if u.get("hours")
                else "whole window" if share is None or share >= 0.999
                else "part of the window")       # no spans recorded: never "whole" at 79 %
        t.add_row(esc(u.get("node", "")), esc(u.get("reason", "")), esc(when),
                  percent(share) if share is not None else "100.0 %")
    return t


def misfit_table(kpis: dict) -> Table | None:
    """Controlled nodes whose identified model misses fresh EPANET runs past the tolerance
    (kpis.json ``model_misfit_nodes``) and how the controller handles them."""
    rows = kpis.get("model_misfit_nodes") or []
    if not rows:
        return None
    t = Table(title="where the identified model misses (validation against fresh EPANET runs)",
              caption="tolerance RMSE 0.005 / max 0.02 mg/L; why and how it is handled: "
                      "kpis.json model_misfit_nodes")
    for c in ("node", "state", "RMSE / max mg/L", "handled by"):
        t.add_column(c)
    for m in rows:
        eps = m.get("safety_zone_mg_L")
        how = (f"left out of the MPC; {', '.join(m['pinned_boosters'])} play the plan"
               if m.get("pinned_boosters") else
               f"error bound {m.get('output_error_bound_mg_L', float('nan')):.3f} vs safety "
               f"zone {eps:.3f} mg/L; bias feedback" if eps is not None
               else str(m.get("handling", "")))
        t.add_row(esc(m.get("node", "")), esc(m.get("state", "")),
                  f"{m.get('validation_rmse_mg_L', float('nan')):.4f} / "
                  f"{m.get('validation_max_abs_mg_L', float('nan')):.3f}", esc(how))
    return t


STAGE_TEXT = {"hydraulics": "predicting the hydraulics of each operational state",
              "partition": "partitioning the network (flow paths per operational state)",
              "identification": "identifying the chlorine models (cached after the first run)",
              "plan": "planning ahead on the nominal plant (joint LP, EPANET replays; cached)",
              "controller": "setting up the controller (QPs, feasible sets)",
              "closed loop": "closed loop against EPANET",
              "clairvoyant": "clairvoyant schedule of this plant (EPANET responses, LPs)",
              "writing": "writing the run directory, baseline and report"}


@app.command("simulate")
@guarded
def simulate(
    scenario: Path = scenario_option(),
    out: Path | None = out_option("Run directory (default: the scenario's outputs.dir, else "
                                  "runs/<name>)."),
    csv: bool | None = typer.Option(None, "--csv/--no-csv", help="Write timeseries.csv "
                                    "(default: the scenario's outputs.csv)."),
    report: bool | None = report_option(),
    quiet: bool = quiet_option(),
    compare_clairvoyant: bool = typer.Option(
        False, "--compare-clairvoyant", help="Also compute the plant's clairvoyant schedule "
        "(1 + boosters x hours EPANET runs): kpis.json gap_to_clairvoyant."),
) -> None:
    """Run a scenario in closed loop against EPANET; writes a run directory and prints KPIs.
    Without --scenario: the thesis benchmark's pipe-17 break, scenarios/pipe17_break.yaml of
    the dwqc repository (run from its root)."""
    loaded, _ = api.load_checked(scenario_file(scenario))
    for note in loaded.notes:
        err_console.print(f"[yellow]warning:[/] {esc(note)}", highlight=False, soft_wrap=True)
    columns = (SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(),
               TextColumn("{task.fields[steps]}"), TimeElapsedColumn(), TimeRemainingColumn())
    # refreshed by our own named daemon thread (not rich's): the pipeline may then fork the
    # partition beside identification on cold caches (pipeline.PROGRESS_THREAD)
    with Progress(*columns, console=err_console, transient=True, disable=quiet,
                  auto_refresh=False) as bar, _ticking(bar, quiet):
        name = esc(loaded.name)
        task = bar.add_task(f"{name}: loading", total=None, steps="")

        def on_stage(stage: str) -> None:   # set-up stages have no step count: phase text
            note_stage(stage)
            text = STAGE_TEXT.get(stage, stage)
            bar.update(task, description=f"{name}: {text}",
                       **({} if stage == "closed loop" else {"total": None, "steps": ""}))

        def progress(k: int, total: int) -> None:
            bar.update(task, completed=k, total=total, steps=f"{k}/{total} control steps")

        result = api.simulate(loaded, out, csv=csv, report=report,
                              progress=progress, on_stage=on_stage,
                              compare_clairvoyant=compare_clairvoyant,
                              startup_s=time.perf_counter() - dwqc_cli.STARTED_S)
    tabled: tuple[str, ...] = ()
    hydraulics_warning(result.kpis.get("hydraulics"))     # first, before any percentage
    if not quiet:
        console.print(kpi_table(result.kpis))
        st = state_table(result.kpis)
        if st is not None:
            console.print(st)
        for extra, prefix in ((unserved_table(result.kpis), "unserved: "),
                              (misfit_table(result.kpis), "model: state ")):
            if extra is not None:
                console.print(extra)
                tabled += (prefix,)
        for w in result.record.warnings[:3]:
            err_console.print(f"[yellow]warning:[/] {esc(w)}", highlight=False, soft_wrap=True)
        if len(result.record.warnings) > 3:
            err_console.print(f"[yellow]warning:[/] ... {len(result.record.warnings) - 3} more "
                              "EPANET warnings (manifest.json)")
    for w in getattr(result, "warnings", ()):   # controller warnings, also with --quiet
        if tabled and w.startswith(tabled):      # shown as a table above
            continue
        err_console.print(f"[yellow]warning:[/] {esc(w)}", highlight=False, soft_wrap=True)
        if "not robustly feasible" in w:
            from dwqc_cli.results.story import feasibility_note
            # no count of steps: the warning above gives the controller's own (a fault-state
            # controller acts on some steps of a run with faults)
            note = feasibility_note(result.kpis)
            if note:
                err_console.print(f"  [dim]what it means:[/] {esc(note)}", highlight=False,
                                  soft_wrap=True)
    console.print(f"results in {esc(result.run_dir)}", highlight=False)
