"""The library API: one function per stage, typed results. The CLI and notebooks call these.

    load(path)             -> LoadedScenario (schema-validated)
    validate(path)         -> list of problems (schema + network), empty when the scenario is good
    write_schema(path)     -> the JSON Schema of scenario files
    partition(path, ...)   -> PartitionResult (zones, controls, critical pipes per state)
    identify(path, ...)    -> identification result (models per state, fit.json)
    models_for(loaded)     -> {state: StateModel}, cached on disk (what controllers use)
    simulate(path, ...)    -> SimulationResult (run directory, KPIs)
    report(run_dirs, ...)  -> path of a self-contained HTML report
    batch(files, ...)      -> batch summary (scenarios x grid x Monte Carlo on Dask)
    scenario_new(inp, ...) -> a generated scenario file for any .inp
"""

from __future__ import annotations

import json
import platform
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from dwqc_cli import __version__
from dwqc_cli.config import LoadedScenario, Scenario, dump_scenario, load_scenario
from dwqc_cli.config.checks import check_scenario, output_problems
from dwqc_cli.control import build_controller
from dwqc_cli.errors import NetworkError, ScenarioError
from dwqc_cli.io import check_output_target
from dwqc_cli.plant import epanet_version, file_sha256, read_network
from dwqc_cli.results import RunDirectory, atomic_write_text, compute_kpis, timeseries_frame
from dwqc_cli.results.tables import parquet_bytes, timeseries_metadata
from dwqc_cli.simulate import RunRecord, run_closed_loop

# the editor schema lives in config/schema.py; re-exported here for the CLI and notebooks
from dwqc_cli.config.schema import SCHEMA_PATH, schema_text, scenario_json_schema, write_schema  # noqa: E402,F401


def load(path: str | Path) -> LoadedScenario:
    """Load and schema-validate a scenario (raises ScenarioError with every problem)."""
    return load_scenario(path)


def validate(path: str | Path) -> list[str]:
    """Every problem of a scenario file, schema and network; [] when it is good."""
    try:
        loaded = load_scenario(path)
        net = network_of(loaded)
    except ScenarioError as exc:
        return exc.problems or [exc.one_line()]
    return (check_scenario(loaded.scenario, net, str(path))
            + output_problems(loaded.scenario, str(path)))


def network_of(loaded: LoadedScenario):
    """The scenario's network; a missing or corrupt .inp is reported against the scenario's
    ``network`` field."""
    try:
        return read_network(loaded.scenario.network)
    except NetworkError as exc:
        raise ScenarioError(f"network {exc.file}: {exc.message}", file=str(loaded.path),
                            field="network", fix=exc.fix) from None


def load_checked(path: str | Path) -> tuple[LoadedScenario, object]:
    """Load a scenario and check it against its network; raise with every problem."""
    loaded = load_scenario(path)
    net = network_of(loaded)
    problems = check_scenario(loaded.scenario, net, str(path))
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise ScenarioError(problems[0] + more, problems=problems)
    return loaded, net


@dataclass(frozen=True)
class SimulationResult:
    run_dir: Path
    kpis: dict
    record: RunRecord
    warnings: tuple[str, ...] = ()   # controller warnings (infeasible steps, inactive boosters)


def default_run_dir(loaded: LoadedScenario) -> Path:
    sc = loaded.scenario
    return Path(sc.outputs.dir) if sc.outputs.dir else Path("runs") / loaded.name


def simulate(path: str | Path | LoadedScenario, out: str | Path | None = None, *,
             csv: bool | None = None, report: bool | None = None,
             progress: Callable[[int, int], None] | None = None) -> SimulationResult:
    """Run a scenario in closed loop against EPANET and write its run directory.

    Files: timeseries.parquet (+ .csv), kpis.json, scenario.resolved.yaml, manifest.json,
    and report.html unless ``report`` is False."""
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    if isinstance(path, LoadedScenario):
        loaded = path
        net = network_of(loaded)
        problems = check_scenario(loaded.scenario, net, str(loaded.path))
        if problems:
            raise ScenarioError(problems[0], problems=problems)
    else:
        loaded, net = load_checked(path)
    sc = loaded.scenario
    # refuse an unsafe or unwritable run directory before any work
    target = check_output_target(Path(out) if out is not None else default_run_dir(loaded))
    stages["load_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    controller = build_controller(sc, net, loaded=loaded, stages=stages)
    stages["controller_setup_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    record = run_closed_loop(sc, net, controller, progress=progress)
    stages["closed_loop_s"] = time.perf_counter() - t2
    kpis = compute_kpis(record)
    write_csv = sc.outputs.csv if csv is None else csv
    t3 = time.perf_counter()
    with RunDirectory(target) as rd:
        df = timeseries_frame(record)
        meta = timeseries_metadata(record, dwqc_version=__version__)
        rd.write_bytes("timeseries.parquet", parquet_bytes(df, meta))
        if write_csv:
            rd.write_text("timeseries.csv", df.to_csv(index=False))
        rd.write_text("kpis.json", json.dumps(kpis, indent=2) + "\n")
        rd.write_text("scenario.resolved.yaml",
                      "# yaml-language-server: $schema=" + str(SCHEMA_PATH) + "\n"
                      + dump_scenario(sc.model_copy(update={"time": sc.time.model_copy(
                          update={"duration": float(record.times[-1])})})))
        extra = getattr(controller, "artifacts", None)
        if callable(extra):
            extra(rd)
            # controllers add to kpis.json (switching events, unserved nodes): the result
            # carries what the file says
            kpis = json.loads(rd.path("kpis.json").read_text())
        # controller warnings (e.g. rfmpc infeasible steps): kpis.json, manifest and the CLI
        ctrl_warnings = list((getattr(controller, "stats", None) or {}).get("warnings") or [])
        stages["write_s"] = time.perf_counter() - t3
        # -- uncontrolled baseline (one plain EPANET run) for the report's comparison --
        if sc.controller.type != "none":
            from dwqc_cli.results.tables import BASELINE, baseline_bytes
            from dwqc_cli.simulate.baseline import run_uncontrolled
            t5, base = time.perf_counter(), run_uncontrolled(sc, net)
            rd.write_bytes(BASELINE, baseline_bytes(base, compute_kpis(base)))
            stages["baseline_s"] = time.perf_counter() - t5
        # -- end of the baseline --
        want_report = sc.outputs.report if report is None else report
        if want_report:
            t4 = time.perf_counter()
            try:
                from dwqc_cli.results.report import write_report
            except ImportError:
                write_report = None
            if write_report is not None:
                write_report([rd.staging], rd.path("report.html"), record=record, kpis=kpis)
            stages["report_s"] = time.perf_counter() - t4
        manifest = {
            "dwqc_version": __version__,
            "epanet_version": epanet_version(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "command": sys.argv,
            "inputs": {**loaded.hashes, str(net.path): file_sha256(net.path)},
            "stages_s": stages,
            "wall_s": time.perf_counter() - t0,
            "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "plant_warnings": record.warnings[:50],
            "controller_warnings": ctrl_warnings[:50],
        }
        rd.write_text("manifest.json", json.dumps(manifest, indent=2) + "\n")
        run_dir = rd.commit()
    return SimulationResult(run_dir=run_dir, kpis=kpis, record=record,
                            warnings=tuple(ctrl_warnings))


def report(run_dirs: "list[str | Path]", out: str | Path | None = None) -> Path:
    """Write the HTML report of ``run_dirs`` (one run, or a comparison of several) and return
    its path; default ``RUN_DIR/report.html`` for one run, ``./report.html`` for several."""
    from dwqc_cli.results.report import write_report

    dirs = [Path(d) for d in run_dirs]
    target = Path(out) if out is not None else (
        dirs[0] / "report.html" if len(dirs) == 1 else Path("report.html"))
    return write_report(dirs, target)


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
             settings=None, plots: bool | None = None) -> IdentifyResult:
    """Identify a model with parameter bounds for every operational state of a scenario.

    Reuses ``.dwqc-cache/identify/<key>/`` beside the scenario when nothing changed (key: .inp
    hash, model-relevant scenario fields, settings, dwqc version). ``out`` also gets the models,
    fit.json, manifest.json and (unless ``plots`` is False) the plots."""
    import shutil
    from dwqc_cli.identify.artifacts import (cache_dir, identify_all, load_models,
                                             write_results)
    from dwqc_cli.identify.pipeline import Settings
    loaded, net = (path, read_network(path.scenario.network)) if isinstance(path, LoadedScenario) \
        else load_checked(path)
    settings = settings or Settings()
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


def models_for(loaded: LoadedScenario, network=None, settings=None) -> dict:
    """{state name: StateModel} for every operational state of ``loaded`` (normal first), from
    the on-disk cache when nothing changed, else identified now. Models span the run plus the
    prediction horizon (n_steps = (duration + Hp) / control_step)."""
    from dwqc_cli.identify.artifacts import models_for as _models_for
    return _models_for(loaded, network, settings)


def scenario_new(inp: str | Path, boosters: int, monitored: int, out: str | Path, *,
                 controller: str = "rfmpc", mode: str = "centralized", duration_h: float = 24.0,
                 overwrite: bool = False):
    """Generate a scenario for ``inp`` (see :mod:`dwqc_cli.scenario_gen`) and write it to
    ``out`` atomically; returns the :class:`dwqc_cli.scenario_gen.GeneratedScenario`."""
    from dwqc_cli.scenario_gen import new_scenario

    out = Path(out)
    if out.exists() and not overwrite:
        raise ScenarioError("file exists", file=str(out), fix="pass --force or another --out")
    gen = new_scenario(inp, boosters, monitored, out=out, controller=controller, mode=mode,
                       duration_h=duration_h, name=out.stem)
    atomic_write_text(out, gen.yaml_text)
    return gen
