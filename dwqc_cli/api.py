"""The library API: one function per stage, typed results. The CLI and notebooks call these;
the stages are sequenced in :mod:`dwqc_cli.pipeline`.

    load(path)             -> LoadedScenario (schema-validated)
    validate(path)         -> list of problems (schema + network), empty when the scenario is good
    write_schema(path)     -> the JSON Schema of scenario files
    partition(path, ...)   -> PartitionResult (zones, controls, critical pipes per state)
    identify(path, ...)    -> identification result (models per state, fit.json)
    models_for(loaded)     -> {state: StateModel}, cached on disk (what controllers use)
    run(path, overrides)   -> RunResults in memory (.node, .link, .band, .baseline, .kpis, .save)
    simulate(path, ...)    -> SimulationResult (run directory, KPIs)
    report(run_dirs, ...)  -> path of a self-contained HTML report
    batch(files, ...)      -> batch summary (scenarios x grid x Monte Carlo on Dask)
    scenario_new(inp, ...) -> a generated scenario file for any .inp
    advise(path, state, .) -> SetPoints of one control step on live measurements (Advisor)
    export(run_dir, inp)   -> a run's booster schedule as a plain EPANET .inp
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping

from dwqc_cli.config import LoadedScenario, load_scenario
from dwqc_cli.config.checks import check_scenario, output_problems, with_network_problems
# the editor schema lives in config/schema.py; re-exported here for the CLI and notebooks
from dwqc_cli.config.schema import SCHEMA_PATH, schema_text, scenario_json_schema, write_schema  # noqa: F401
from dwqc_cli.errors import NetworkError, ScenarioError
from dwqc_cli.pipeline import (PROGRESS_THREAD, default_run_dir,  # noqa: F401
                               identification_settings, identified_models, load_checked,
                               network_of)
from dwqc_cli.pipeline import run as _run
from dwqc_cli.pipeline import simulate as _simulate
from dwqc_cli.plant import read_network
from dwqc_cli.io import atomic_write_text
from dwqc_cli.results.run import RunResults
from dwqc_cli.simulate import RunRecord


def load(path: str | Path) -> LoadedScenario:
    """Load and schema-validate a scenario (raises ScenarioError with every problem)."""
    return load_scenario(path)


def validate(path: str | Path) -> list[str]:
    """Every problem of a scenario file, schema and network; [] when it is good."""
    try:
        loaded = load_scenario(path)
        net = network_of(loaded)
    except ScenarioError as exc:
        exc = with_network_problems(exc, network_of)
        return exc.problems or [exc.one_line()]
    return (check_scenario(loaded.scenario, net, str(path))
            + output_problems(loaded.scenario, str(path)))


def hydraulics_check(path: str | Path | LoadedScenario) -> dict:
    """Whether EPANET's hydraulics of the scenario's fault-free plant are physical (one
    hydraulic run): kpis.json's ``hydraulics`` block (see
    :func:`dwqc_cli.hydraulics.physical.pressure_check`). Raises ScenarioError for a scenario
    that does not validate."""
    from dwqc_cli.hydraulics.physical import scenario_hydraulics
    loaded, net = load_checked(path)
    return scenario_hydraulics(loaded.scenario, net)


def run(scenario: str | Path | LoadedScenario, overrides: Mapping[str, Any] | None = None, *,
        progress: Callable[[int, int], None] | None = None, baseline: bool = True,
        compare_clairvoyant: bool = False, controller: Any = None) -> RunResults:
    """Run a scenario in memory and return its results; nothing is written.

    ``overrides``: dotted keys -> values (``{"controller.safety_zone": 0.02}``). The result has
    ``.node["chlorine_mg_L"]``, ``.link["flow"]`` (wide DataFrames: a ``TimedeltaIndex`` named
    ``time``, one column per element under the .inp's text ids), ``.monitored`` /
    ``.boosters``, ``.band``, the same frames for ``.baseline`` (uncontrolled) and
    ``.constant`` (constant dosing), ``.plot_chlorine()`` / ``.plot_boosters()``, ``.kpis``
    (kpis.json) and ``.save(dir)`` (the CLI's run directory).
    ``compare_clairvoyant``: kpis ``gap_to_clairvoyant`` against the plant's clairvoyant
    schedule (1 + boosters x hours EPANET runs more); ``controller``: your own controller
    object (:class:`dwqc_cli.Controller` protocol) in place of the scenario's, with the same
    KPIs, yardsticks and report."""
    return _run(scenario, overrides, progress=progress, baseline=baseline,
                compare_clairvoyant=compare_clairvoyant, controller=controller)


@dataclass(frozen=True)
class SimulationResult:
    run_dir: Path
    kpis: dict
    record: RunRecord
    warnings: tuple[str, ...] = ()   # controller warnings (infeasible steps, inactive boosters)
    results: RunResults | None = None


def simulate(path: str | Path | LoadedScenario, out: str | Path | None = None, *,
             csv: bool | None = None, report: bool | None = None,
             progress: Callable[[int, int], None] | None = None,
             on_stage: Callable[[str], None] | None = None,
             overrides: Mapping[str, Any] | None = None,
             compare_clairvoyant: bool = False, controller: Any = None,
             startup_s: float | None = None) -> SimulationResult:
    """Run a scenario in closed loop against EPANET and write its run directory (``out``, else
    ``outputs.dir``, else ``runs/<name>``; checked before any work).

    Files: timeseries.parquet (+ .csv), kpis.json, scenario.resolved.yaml, manifest.json, the
    controller's records, baseline.parquet and report.html unless ``report`` is False;
    ``compare_clairvoyant``: kpis.json ``gap_to_clairvoyant``; ``controller``: your own
    controller object (see :func:`run`); ``startup_s``: seconds the caller spent before this
    call (the CLI: imports and checks), kept as the run's first stage ``startup_s``."""
    res, run_dir = _simulate(path, out, overrides=overrides, csv=csv, report=report,
                             progress=progress, on_stage=on_stage,
                             compare_clairvoyant=compare_clairvoyant, controller=controller,
                             startup_s=startup_s)
    return SimulationResult(run_dir=run_dir, kpis=res.kpis, record=res.record,
                            warnings=res.warnings, results=res)


def report(run_dirs: "list[str | Path]", out: str | Path | None = None) -> Path:
    """Write the HTML report of ``run_dirs`` (one run, or a comparison of several) and return
    its path; default ``RUN_DIR/report.html`` for one run, ``./report.html`` for several."""
    from dwqc_cli.results.report import write_report

    from dwqc_cli.io.outputs import check_report_target
    dirs = [Path(d) for d in run_dirs]
    target = Path(out) if out is not None else (
        dirs[0] / "report.html" if len(dirs) == 1 else Path("report.html"))
    # never over a file that is not one of dwqc's reports, checked before any work
    return write_report(dirs, check_report_target(target))


def batch(files: "list[str | Path]", out: str | Path = "runs/batch", *,
          grid: "list[str] | None" = None, monte_carlo: int | None = None, seed: int = 0,
          workers: int | None = None, scheduler: str | None = None, report: bool | None = None,
          progress=None):
    """Expand ``files`` x ``grid`` (``key=v1,v2`` strings) x ``monte_carlo`` samples into runs,
    execute those not yet complete in ``out`` on Dask (LocalCluster of ``workers`` processes,
    or the scheduler at ``scheduler``) and write ``out/summary.parquet``. Returns a
    :class:`dwqc_cli.batch.BatchResult`. See :mod:`dwqc_cli.batch.expand` for the rules."""
    from dwqc_cli.batch import expand, parse_grid, run_batch

    specs = expand(files, parse_grid(grid or []), monte_carlo=monte_carlo, seed=seed)
    options = {"files": [str(f) for f in files], "grid": list(grid or []),
               "monte_carlo": monte_carlo, "seed": seed, "workers": workers,
               "scheduler": scheduler, "report": report}
    return run_batch(specs, out, workers=workers, scheduler=scheduler, report=report,
                     progress=progress, options=options)


def partition(path: str | Path | LoadedScenario, *, select_boosters: int | None = None,
              thresholds=None):
    """Flow-path analysis and partition of every operational state of a scenario
    (:class:`dwqc_cli.partition.PartitionResult`). ``select_boosters`` K also proposes K booster
    locations (greedy coverage); a scenario without boosters is then partitioned with them."""
    from dataclasses import replace as _replace

    from dwqc_cli.partition import Thresholds, select_boosters as _select
    from dwqc_cli.partition import partition as _partition
    loaded = path if isinstance(path, LoadedScenario) else load_scenario(path)
    net = read_network(loaded.scenario.network)
    th = thresholds or Thresholds()
    proposed: list[str] = []
    if select_boosters:
        proposed = _select(loaded, select_boosters, net, thresholds=th)
    boosters = proposed if (proposed and not loaded.scenario.boosters) else None
    result = _partition(loaded, net, thresholds=th, boosters=boosters)
    return _replace(result, proposed_boosters=proposed) if proposed else result


# --------------------------------------------------------------------------- identification
# identify(path, out=None, settings=None) -> IdentifyResult   (dwqc identify; cached on disk)
# models_for(loaded, network=None)        -> {state name: StateModel}  (controllers call this)

@dataclass(frozen=True)
class IdentifyResult:
    scenario: str
    directory: Path
    fit: dict
    models: dict
    cached: bool
    wall_s: float


def identify(path: str | Path | LoadedScenario, out: str | Path | None = None, *,
             workers: int | None = None, plots: bool | None = None) -> IdentifyResult:
    """Identify a model with parameter bounds for every operational state of a scenario, with
    the scenario's ``identification`` settings (what ``simulate`` uses too).

    Reuses ``.dwqc-cache/identify/<key>/`` beside the scenario when nothing changed (key: .inp
    hash, model-relevant scenario fields, settings, dwqc version, code). ``out`` also gets the
    models, fit.json, manifest.json and (unless ``plots`` is False) the plots."""
    import shutil
    from dwqc_cli.identify.artifacts import (cache_dir, check_identify_out, identify_all,
                                             load_models, write_results)
    loaded, net = load_checked(path)
    if out is not None:
        check_identify_out(out)            # a foreign directory is refused before any work
    settings = identification_settings(loaded.scenario, workers)
    cdir = cache_dir(loaded, net, settings)
    models = load_models(cdir)
    cached = models is not None and (cdir / "fit.json").is_file()
    t0 = time.perf_counter()
    results = None
    if models is None or (out is not None and plots is not False):
        results, wall = identify_all(loaded, net, settings)
        write_results(cdir, loaded, net, settings, results, wall)
        models = {r.model.state: r.model for r in results}
        cached = False
    target = cdir
    if out is not None:
        target = Path(out)
        if results is not None:
            write_results(target, loaded, net, settings, results, wall, plots=plots is not False)
        else:
            shutil.copytree(cdir, target, dirs_exist_ok=True)
    fit = json.loads((target / "fit.json").read_text())
    return IdentifyResult(scenario=loaded.name, directory=target, fit=fit, models=models,
                          cached=cached, wall_s=time.perf_counter() - t0)


def models_for(loaded: LoadedScenario, network=None) -> dict:
    """{state name: StateModel} for every operational state of ``loaded`` (normal first), from
    the on-disk cache when nothing changed, else identified now (the scenario's
    ``identification`` settings). Models span the run plus the prediction horizon."""
    return identified_models(loaded, network if network is not None else network_of(loaded))


def scenario_new(inp: str | Path, boosters: int, monitored: int, out: str | Path, *,
                 controller: str = "rfmpc", mode: str | None = None, duration_h: float = 24.0,
                 overwrite: bool = False, booster_type: str = "SETPOINT",
                 band: tuple[float, float] = (0.2, 0.4)):
    """Generate a scenario for ``inp`` (see :mod:`dwqc_cli.scenario_gen`) and write it to
    ``out`` atomically; returns the :class:`dwqc_cli.scenario_gen.GeneratedScenario`.
    ``mode`` None: the generator's choice from the partition's regions; ``band`` (low, high)
    mg/L."""
    from dwqc_cli.scenario_gen import new_scenario

    out = Path(out)
    from dwqc_cli.io.outputs import refuse_inside_package
    refuse_inside_package(out, "--out", "scenarios")
    if out.is_symlink() or out.is_dir():
        raise ScenarioError("is a directory or a symbolic link, not a scenario file",
                            file=str(out), field="--out",
                            fix="give a file path, e.g. scenarios/NAME.yaml")
    if out.exists() and Path(inp).exists() and out.resolve() == Path(inp).resolve():
        raise ScenarioError("is the network itself; dwqc never replaces a user's .inp",
                            file=str(out), field="--out",
                            fix="give a scenario path, e.g. scenarios/NAME.yaml")
    if out.exists() and not overwrite:
        raise ScenarioError("file exists", file=str(out), fix="pass --force or another --out")
    if not Path(inp).is_file():
        raise NetworkError("network file not found", file=str(inp),
                           fix="check the --inp path (an EPANET .inp file)")
    gen = new_scenario(inp, boosters, monitored, out=out, controller=controller, mode=mode,
                       duration_h=duration_h, name=out.stem, booster_type=booster_type,
                       band=(float(band[0]), float(band[1])))
    check = scenario_new_hydraulics(gen)
    if not check.get("physical", True):
        # said in the file too, beside the generator's own warnings, where the user reads it
        lines = gen.yaml_text.split("\n")
        lines.insert(2, f"# WARNING: hydraulics not physical: {check['message']}")
        gen = replace(gen, yaml_text="\n".join(lines))
    atomic_write_text(out, gen.yaml_text)
    return gen


def scenario_new_hydraulics(gen) -> dict:
    """:func:`hydraulics_check` of a generated scenario (``scenario_new``'s result), from the
    hydraulics its generation already ran (cached in memory)."""
    from dwqc_cli.hydraulics.physical import scenario_hydraulics
    return scenario_hydraulics(gen.scenario, read_network(gen.scenario.network))


def advise(scenario: str | Path | LoadedScenario, state_dir: str | Path, measurements=None, *,
           at=None, out: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
           start=None):
    """One control step of the scenario's controller on real measurements
    (:class:`dwqc_cli.operation.Advisor`): reads ``measurements`` (a CSV/Parquet/JSON-lines
    file, a DataFrame or None), commits the step to ``state_dir`` and returns its
    :class:`~dwqc_cli.operation.SetPoints` (mg/L; MASS boosters mg/min), written to ``out``
    (CSV or JSON, atomically) when given. ``at``: the step's clock time (ISO 8601) or seconds
    since the state's start; None: the newest reading's. ``start``: a new state's step 0 (the
    clock time of the scenario's time 0); default the first call's time."""
    from dwqc_cli.io.outputs import check_file_target, is_dwqc_setpoints, refuse_inside_package
    from dwqc_cli.operation import Advisor
    refuse_inside_package(state_dir, "--state", "controller states")
    if out is not None:         # before any work: a new file or one advise wrote
        check_file_target(out, owned=is_dwqc_setpoints, what="set-points",
                          fix="give a new file (e.g. setpoints.csv) or one 'dwqc advise "
                          "--out' wrote")
    sp = Advisor(scenario, state_dir, overrides=overrides, start=start).step(at, measurements)
    if out is not None:
        sp.write(out)
    return sp


def export(run_dir: str | Path, inp: str | Path) -> tuple[Path, list[str]]:
    """A run directory's network with every booster's applied schedule as an EPANET time
    pattern, written to ``inp``; returns (the path, what the file does not hold)
    (:func:`dwqc_cli.operation.export.export_inp`)."""
    from dwqc_cli.operation.export import export_inp
    return export_inp(run_dir, inp)
