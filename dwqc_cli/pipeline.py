"""The pipeline: one run, stage by stage, top to bottom.

    scenario file (+ overrides) --load_checked-->  LoadedScenario, Network   (checked once)
      --Hydraulics------------>  operational states and their predicted hydraulics (computed
                                 once, when the residual detector or an uncached partition
                                 needs them)
      --partition_states------>  [StateInfo] per operational state   (cached on disk)
      --identified_models----->  {state: StateModel}   (identification settings from the
                                                        scenario; cached on disk)
      --resolve_safety_zone--->  {monitored node: mg/L}  (the one place it is resolved)
      --feedforward_plan------>  Plan   (``feedforward: plant_schedule``: the best joint
                                 schedule shown on the nominal plant; cached on disk)
      --build_controller------>  Controller   (from ControllerInputs: nothing fetched inside)
      --run_closed_loop------->  RunRecord    (EPANET in the loop)
      --controller.outputs---->  its records; compute_kpis -> kpis   (written once), with
                                 the nodes it cannot serve and why (serviceability)
      --run_uncontrolled------>  the baseline for the report (one plain EPANET run)
    -> RunResults (in memory; .save(dir) writes the run directory)

Each stage reads only the typed output of the stages before it. :func:`run` stops at
:class:`~dwqc_cli.results.run.RunResults`; :func:`simulate` also writes the run directory,
checking the target before any work. ``dwqc simulate``, :mod:`dwqc_cli.api`, the batch
workers and notebooks (``dwqc_cli.run``) all go through here.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from dwqc_cli.config import LoadedScenario, load_scenario
from dwqc_cli.config.checks import check_scenario, with_network_problems
from dwqc_cli.config.overrides import with_overrides
from dwqc_cli.control import (ControllerInputs, build_controller, needs, resolve_safety_zone,
                              states_from_partition)
from dwqc_cli.control.inputs import Plan
from dwqc_cli.planning.replay import constant_reach
from dwqc_cli.planning.service import confirmed_by_runs, serviceability
from dwqc_cli.errors import NetworkError, PlantError, ScenarioError
from dwqc_cli.hydraulics.physical import run_hydraulics
from dwqc_cli.io import check_output_target
from dwqc_cli.plant import read_network
from dwqc_cli.plant.responses import forget_runs
from dwqc_cli.results.kpis import compute_kpis, in_band_by_step, in_band_where_attainable
from dwqc_cli.results.misfits import model_misfits
from dwqc_cli.results.run import RunResults, write_run_directory
from dwqc_cli.results.rundir import recover_target
from dwqc_cli.results.story import undetected_faults
from dwqc_cli.simulate import run_closed_loop
from dwqc_cli.simulate.baseline import run_constant_dosing, run_uncontrolled

CACHE_DIR = ".dwqc-cache"
Stage = Callable[[str], None]      # told the name of each stage as it starts


# --------------------------------------------------------------------------- the stages

def network_of(loaded: LoadedScenario):
    """The scenario's network; a missing or corrupt .inp is reported against the scenario's
    ``network`` field."""
    try:
        return read_network(loaded.scenario.network)
    except NetworkError as exc:
        raise ScenarioError(f"network {exc.file}: {exc.message}", file=str(loaded.path),
                            field="network", fix=exc.fix) from None


def load_checked(source: str | Path | LoadedScenario,
                 overrides: Mapping[str, Any] | None = None) -> tuple[LoadedScenario, Any]:
    """Load a scenario (a path or an already loaded one), apply ``overrides`` (dotted keys,
    e.g. ``{"controller.safety_zone": 0.02}``) and check it against its network; raise a
    ScenarioError with every problem."""
    try:
        loaded = source if isinstance(source, LoadedScenario) else load_scenario(source)
    except ScenarioError as exc:
        raise with_network_problems(exc, network_of) from None
    if overrides:
        loaded = with_overrides(loaded, overrides)
    net = network_of(loaded)
    problems = check_scenario(loaded.scenario, net, str(loaded.path))
    if problems:
        raise ScenarioError.of(problems)
    return loaded, net


def cache_dir(loaded: LoadedScenario) -> Path:
    """Where the verified caches of a scenario live: ``.dwqc-cache/`` beside its file."""
    return Path(loaded.path).resolve().parent / CACHE_DIR


def identification_settings(scenario, workers: int | None = None):
    """The identification settings of a scenario (its ``identification`` section): what
    ``dwqc identify`` and ``dwqc simulate`` both use, so they share one cache entry.
    ``workers`` (EPANET processes) does not change the models."""
    from dwqc_cli.identify.pipeline import Settings
    return Settings(**scenario.identification.model_dump(), workers=workers)


class Hydraulics:
    """The predicted hydraulics of every operational state (``normal``, each plant fault,
    overlapping faults), computed on first use and once: the partition needs them only when
    it is not cached, the residual fault detector always."""

    def __init__(self, loaded: LoadedScenario, net):
        self.loaded, self.net = loaded, net
        self._states = None

    def states(self) -> list:
        if self._states is None:
            from dwqc_cli.hydraulics import operational_states
            self._states = operational_states(self.loaded, self.net)
        return self._states

    def predicted(self) -> dict:
        """{frozenset(active faults): HydraulicRecord} of every state that solves."""
        return {frozenset(o.active_faults): o.record for o in self.states() if o.ok}


def predicted_hydraulics(loaded: LoadedScenario, net) -> dict:
    """{frozenset(active faults): HydraulicRecord} of every operational state that solves."""
    return Hydraulics(loaded, net).predicted()


def partition_states(loaded: LoadedScenario, net, hydraulics: Hydraulics | None = None) -> list:
    """The partition of every operational state (:class:`~dwqc_cli.control.StateInfo`)."""
    from dwqc_cli.partition.cache import cached_partition
    hyd = hydraulics or Hydraulics(loaded, net)
    return states_from_partition(cached_partition(loaded, net, states=hyd.states))


def identified_models(loaded: LoadedScenario, net, workers: int | None = None) -> dict:
    """{state: StateModel} of every operational state, normal first, from the verified cache
    when nothing changed, else identified now."""
    from dwqc_cli.identify.artifacts import models_for
    return dict(models_for(loaded, net, identification_settings(loaded.scenario, workers)))


def plant_cache_key(loaded: LoadedScenario, net) -> tuple[str, ...]:
    """The cache entries (partition, identification) a run of ``loaded`` reads, as a key: two
    runs with the same key (e.g. the Monte-Carlo seeds of one scenario) share them; () when
    its controller reads neither."""
    want = needs(loaded.scenario)
    key: list[str] = []
    if "partition" in want:
        from dwqc_cli.partition.cache import partition_key
        key.append("partition:" + partition_key(loaded, net))
    if "models" in want:
        from dwqc_cli.identify.artifacts import cache_key
        key.append("identify:" + cache_key(loaded, net, identification_settings(loaded.scenario)))
    return tuple(key)


def warm_caches(loaded: LoadedScenario, net=None) -> tuple[str, ...]:
    """Compute (or verify) what a run of ``loaded`` reads from the caches: the partition, the
    models, the feedforward plan, the controller's offline feasible sets (built with the
    controller, which is then dropped) and the joint attainability check, so that runs started
    afterwards find them;
    returns :func:`plant_cache_key`."""
    net = net if net is not None else network_of(loaded)
    key = plant_cache_key(loaded, net)
    if key:
        inputs = controller_inputs(loaded, net)
        build_controller(loaded.scenario, net, inputs)
        serviceability_of(loaded.scenario, inputs, net)
    return key


def identification_fit(loaded: LoadedScenario, net) -> dict:
    """fit.json of the scenario's cached models ({} when there is none): per state the
    validation errors and ``missed_nodes`` (nodes whose fit misses, why and how the controller
    handles them)."""
    import json
    from dwqc_cli.identify.artifacts import cache_dir as identify_cache_dir
    from dwqc_cli.io.safefile import read_capped
    p = identify_cache_dir(loaded, net, identification_settings(loaded.scenario)) / "fit.json"
    try:
        return json.loads(read_capped(p, 64 << 20).decode("utf-8"))
    except (OSError, ValueError):
        return {}


# The CLI's progress display refreshes from a daemon thread of this name: it only redraws the
# terminal, so a fork beside it is safe once the child leaves the parent's stdio alone
# (:func:`_partition_quietly`). Any other thread (a Dask worker's) rules the fork out.
PROGRESS_THREAD = "dwqc-progress"


def _partition_quietly(loaded: LoadedScenario, net) -> None:
    """The forked child's work: the partition, cached; its stdout/stderr are fresh handles to
    the null device and warnings are off, so it never takes a lock the parent's progress
    thread may have held at the fork."""
    import os
    import sys
    import warnings

    from dwqc_cli.io.lifeline import die_with_parent
    die_with_parent()                   # never outlives a killed parent
    sys.stdout = sys.stderr = open(os.devnull, "w")
    warnings.simplefilter("ignore")
    partition_states(loaded, net)


def _partition_beside(loaded: LoadedScenario, net):
    """A child process computing and caching the partition while this one identifies the
    models: the two are independent, and on cold caches the partition (1.4 s on pipe17_break)
    then runs while identification builds its first state's structure on one core. None
    (nothing started) when either is cached already, where fork is unavailable, or in a
    daemonic process or one with threads other than the CLI's progress display (a Dask worker:
    forking threads is not safe). The child is daemonic (ended with this process); its cache
    entry is written atomically, so a killed run leaves nothing half-written."""
    import multiprocessing as mp
    import threading

    from dwqc_cli.identify.artifacts import cache_dir as identify_dir
    from dwqc_cli.io.cache import open_entry
    from dwqc_cli.partition.cache import entry_dir
    others = [t for t in threading.enumerate() if t is not threading.current_thread()]
    if ("fork" not in mp.get_all_start_methods() or mp.current_process().daemon
            or any(not (t.daemon and t.name == PROGRESS_THREAD) for t in others)):
        return None
    d = entry_dir(loaded, net)
    if (open_entry(d, d.name) is not None
            or identify_dir(loaded, net, identification_settings(loaded.scenario)).is_dir()):
        return None
    child = mp.get_context("fork").Process(target=_partition_quietly, args=(loaded, net),
                                           daemon=True, name="dwqc-partition")
    child.start()
    return child


def controller_inputs(loaded: LoadedScenario, net, *, stages: dict | None = None,
                      on_stage: Stage | None = None, models: dict | None = None,
                      states: list | None = None, want: set | None = None) -> ControllerInputs:
    """Run the stages the scenario's controller reads (:func:`dwqc_cli.control.needs`, or
    ``want``) and resolve the safety zone. ``models``/``states`` given are used as they are
    (tests with synthetic models)."""
    sc = loaded.scenario
    want = needs(sc) if want is None else set(want)
    stages = stages if stages is not None else {}

    def timed(name: str, fn, *args):
        if on_stage is not None:
            on_stage(name)
        t = time.perf_counter()
        out = fn(*args)
        stages[f"{name}_s"] = time.perf_counter() - t
        return out

    hyd = Hydraulics(loaded, net)
    predicted = timed("hydraulics", hyd.predicted) if "hydraulics" in want else None
    child = (_partition_beside(loaded, net)
             if states is None and models is None and {"partition", "models"} <= want else None)
    if child is not None:
        # cold caches: the partition is computed (and cached) by a child process while this
        # one identifies; partition_s below is then only the wait for it and the cache read
        models = timed("identification", identified_models, loaded, net)
        child.join()
    if states is None and "partition" in want:
        states = timed("partition", partition_states, loaded, net, hyd)
    if models is None and "models" in want:
        models = timed("identification", identified_models, loaded, net)
    safety, warns = resolve_safety_zone(sc, models, net)
    inputs = ControllerInputs(models=models or {}, states=states or [], predicted=predicted,
                              safety_zone=safety, warnings=tuple(warns),
                              cache_dir=cache_dir(loaded))
    if "plan" not in want:
        c = sc.controller
        if getattr(c, "feedforward", "none") != "none":     # economic: no anchor, no reference
            return dataclasses.replace(inputs, warnings=inputs.warnings + (
                "feedforward: plant_schedule is not used with objective economic (it has no "
                "input anchor and no reference)",))
        return inputs
    plan, why = timed("plan", feedforward_plan, sc, inputs, net)
    return dataclasses.replace(inputs, plan=plan, warnings=inputs.warnings + tuple(why))


def feedforward_plan(scenario, inputs: ControllerInputs, net) -> tuple[Plan | None, list[str]]:
    """(the feedforward plan, what to tell the user): the best joint schedule shown on the
    *nominal* plant (the scenario without its faults and uncertainty: the plan is made before
    the run, from what is known then), :mod:`dwqc_cli.planning.replay`, and its EPANET
    response. The same for every uncertainty seed, unless ``identification.uncertainty``
    identifies each seed's own models (then each gets its own plan). Without a joint schedule
    it is constant dosing (:func:`~dwqc_cli.planning.replay.constant_reach`; None if that fails)."""
    from dwqc_cli.config.models import Uncertainty
    from dwqc_cli.planning.faults import declared_plant_faults
    unc = scenario.uncertainty if not scenario.uncertainty.active else Uncertainty()
    nominal = scenario.model_copy(update={     # sensor faults change no plant: kept, so that a
        "faults": [f for f in scenario.faults if f.type == "sensor_fault"],   # fault-free run
        "uncertainty": unc})                   # shares its own check's cache entry
    service = serviceability_of(nominal, inputs, net, faults=declared_plant_faults(scenario))
    p, why = service.plant if service is not None else None, []
    if p is None or p.schedule is None or p.response is None:
        note = service.plant_note if service is not None and service.plant_note else \
            "the joint LP found no schedule"
        try:
            p = constant_reach(nominal, net)
        except (PlantError, NetworkError) as exc:
            return None, [f"feedforward: no plan ({note}; nor constant dosing: {exc.one_line()})"]
        why = [f"feedforward: {note}; the plan is constant dosing (the initial values)"]
    yc, um = (a if a is None else np.asarray(a, float) for a in (p.constant_response, p.model_input))
    return Plan(u=np.asarray(p.schedule, float), y=np.asarray(p.response, float),
                source=p.chosen, y_constant=yc, u_model=um, shown=p.summary()), why


def serviceability_of(scenario, inputs: ControllerInputs, net=None, faults=()):
    """What the boosters can do for each monitored node in the normal state, with the reasons
    (:func:`dwqc_cli.planning.service.serviceability`; with ``net`` the joint claim is
    checked on the plant, :mod:`dwqc_cli.planning.replay`, each candidate also under the
    declared plant ``faults`` when given); None for controllers without models."""
    normal = inputs.normal
    if not inputs.models or normal is None:
        return None
    model = inputs.models.get("normal", next(iter(inputs.models.values())))
    c = scenario.controller
    horizon = int(round(getattr(c, "prediction_horizon", 86400.0)
                        / float(scenario.time.control_step)))
    root = Path(inputs.cache_dir) if inputs.cache_dir is not None else None
    return serviceability(scenario, model, normal.controls, horizon,
                          cache_dir=root / "joint" if root else None, network=net,
                          plant_cache_dir=root / "plant_reach" if root else None,
                          disconnected=getattr(normal, "disconnected", ()), faults=faults)


# --------------------------------------------------------------------------- a run

def run(source: str | Path | LoadedScenario, overrides: Mapping[str, Any] | None = None, *,
        progress: Callable[[int, int], None] | None = None, on_stage: Stage | None = None,
        baseline: bool = True, compare_clairvoyant: bool = False,
        controller: Any = None) -> RunResults:
    """Run a scenario in closed loop against EPANET, in memory (nothing written).

    ``overrides``: dotted scenario keys -> values; ``progress(k, K)`` after each control step;
    ``on_stage(name)`` as each set-up stage starts; ``baseline``: also run the uncontrolled
    plant (one plain EPANET run) for the comparison in the report; ``compare_clairvoyant``:
    also compute the clairvoyant schedule of the plant (kpis ``gap_to_clairvoyant``);
    ``controller``: your own controller object (the :class:`dwqc_cli.Controller` protocol)
    instead of the scenario's, with the same KPIs, yardsticks and report (its ``needs``
    attribute names the stage outputs its ``setup(scenario, network, inputs)`` reads)."""
    t0 = time.perf_counter()
    stages: dict[str, float] = {}
    loaded, net = load_checked(source, overrides)
    stages["load_s"] = time.perf_counter() - t0
    res = _run_loaded(loaded, net, stages, progress=progress, on_stage=on_stage,
                      baseline=baseline, compare_clairvoyant=compare_clairvoyant,
                      controller=controller)
    _rest(stages, t0)
    res.overrides = dict(overrides or {})
    return res


def _rest(stages: dict, t0: float) -> None:
    """``stages['other_s']``: the run's time since ``t0`` that no stage timed, so that the
    stages add up to the run's wall time (``startup_s``, the caller's time before ``t0``,
    aside)."""
    timed = sum(v for k, v in stages.items() if k != "startup_s")
    stages["other_s"] = max(0.0, time.perf_counter() - t0 - timed)


def _constant_dosing(sc, net, inputs: ControllerInputs, outputs, stages: dict,
                     force: bool = False):
    """The constant-dosing yardstick (every booster at its initial value) for controllers
    that move the boosters (``force``: a controller object given to :func:`run`); None for
    the yardsticks themselves (none, constant, clairvoyant) or when it fails."""
    if (type(sc.controller).yardstick and not force) or not sc.boosters:
        return None
    t = time.perf_counter()
    try:
        return run_constant_dosing(sc, net, safety_zone=inputs.safety_zone)
    except (PlantError, NetworkError) as exc:
        outputs.warnings.append(f"constant-dosing comparison not run: {exc.one_line()}")
        return None
    finally:
        stages["constant_dosing_s"] = time.perf_counter() - t


def _constant_kpis(sc, net, record, service) -> dict:
    """kpis.json ``constant_dosing``: the boosters' values and what holding them did."""
    from dwqc_cli.planning.values import initial_values
    k = compute_kpis(record)
    out = {"values_mg_L": dict(zip(sc.booster_ids, map(float, initial_values(sc, net)))),
           "in_band_fraction_overall": k["in_band_fraction_overall"],
           "in_band_fraction": k["in_band_fraction"],
           "chlorine_injected_kg": k.get("chlorine_injected_kg")}
    if service is not None:
        out["in_band_fraction_where_attainable"] = in_band_where_attainable(
            record, service.attainable)["in_band_fraction_where_attainable"]
    return out


def _own_controller(sc, net, obj, inputs: ControllerInputs):
    """``obj`` (``run(..., controller=obj)``) set up and guarded like ``type: python``: its
    ``setup(scenario, network, inputs)`` is called when it has one."""
    from dwqc_cli.control.external import Guarded
    if hasattr(obj, "setup"):
        obj.setup(sc, net, inputs)
    return Guarded.of(obj, sc, net, label=getattr(obj, "label", type(obj).__name__))


def _run_loaded(loaded: LoadedScenario, net, stages: dict, *, progress=None,
                on_stage: Stage | None = None, baseline: bool = True,
                compare_clairvoyant: bool = False, controller=None) -> RunResults:
    """The stages after loading (see the module); long because it is the one place that
    sequences them, each timed into ``stages``."""
    sc = loaded.scenario
    own = controller
    want = set(getattr(own, "needs", ()) or ()) if own is not None else None
    inputs = controller_inputs(loaded, net, stages=stages, on_stage=on_stage, want=want)
    if on_stage is not None:
        on_stage("controller")
    t = time.perf_counter()
    controller = (build_controller(sc, net, inputs) if own is None
                  else _own_controller(sc, net, own, inputs))
    stages["controller_setup_s"] = time.perf_counter() - t
    if on_stage is not None:
        on_stage("closed loop")
    t = time.perf_counter()
    record = run_closed_loop(sc, net, controller, progress=progress,
                             safety_zone=inputs.safety_zone)
    stages["closed_loop_s"] = time.perf_counter() - t
    outputs = controller.outputs()
    base = None
    if baseline and (own is not None or sc.controller.type != "none"):
        t = time.perf_counter()
        try:        # the report's comparison and a check of the reach claims
            base = run_uncontrolled(sc, net, safety_zone=inputs.safety_zone)
        except (PlantError, NetworkError) as exc:
            outputs.warnings.append(f"uncontrolled baseline not run: {exc.one_line()}")
        stages["baseline_s"] = time.perf_counter() - t
    const = (_constant_dosing(sc, net, inputs, outputs, stages, force=own is not None)
             if baseline else None)
    t = time.perf_counter()
    service = serviceability_of(sc, inputs, net)
    if service is not None:     # what EPANET runs held in band was within reach
        n = service.attainable.shape[0]
        held = in_band_by_step(record, n)
        for other in (base, const):
            if other is not None:
                held |= in_band_by_step(other, n)
        service = confirmed_by_runs(sc, service, held, float(sc.time.control_step))
    stages["reach_s"] = time.perf_counter() - t
    t = time.perf_counter()
    unserved = service.records if service is not None else []
    if service is not None and service.plant_note:
        outputs.warnings.append(service.plant_note)
    outputs.warnings.extend(f"unserved: {u['detail']}" for u in unserved)
    c = sc.controller
    pins = (record.controller_stats or {}).get("pinned_boosters")
    misfits = (model_misfits(identification_fit(loaded, net), inputs.safety_zone,
                             inputs.plan.source if inputs.plan is not None else None,
                             getattr(c, "feasibility_every", 0) > 0, pins) if inputs.models else [])
    outputs.warnings.extend(
        f"model: state {m['state']}, node {m['node']}: validation RMSE "
        f"{m['validation_rmse_mg_L']:.4f} / max {m['validation_max_abs_mg_L']:.4f} mg/L: "
        f"{m['reason']}; {m['handling']}" for m in misfits)
    kpis = compute_kpis(record)
    if own is not None:
        kpis["controller"] = "python"
    kpis["controller_label"] = (controller.label if isinstance(getattr(controller, "label", None),
                                                               str) else type(sc.controller).label)
    kpis["hydraulics"] = run_hydraulics(loaded, net, record)
    kpis.update(outputs.kpis)
    kpis["unserved_nodes"] = unserved + list(outputs.kpis.get("unserved_nodes", []))
    if service is not None:
        kpis.update(in_band_where_attainable(record, service.attainable))
        kpis["joint_attainability_checked"] = bool(service.joint is not None
                                                     and service.joint.solved)
        if service.plant is not None:
            kpis["joint_reach_on_plant"] = service.plant.summary()
    kpis["model_misfit_nodes"] = misfits
    if inputs.plan is not None:
        kpis["feedforward"] = inputs.plan.kpis()
    if const is not None:
        kpis["constant_dosing"] = _constant_kpis(sc, net, const, service)
    kpis["solver"].update(outputs.solver)
    outputs.warnings.extend(undetected_faults(kpis, sc))
    kpis["solver"]["warnings"] = list(outputs.warnings)
    stages["kpis_s"] = time.perf_counter() - t
    if compare_clairvoyant and "gap_to_clairvoyant" not in kpis:   # (a clairvoyant run has it)
        if on_stage is not None:
            on_stage("clairvoyant")
        t = time.perf_counter()
        from dwqc_cli.control.clairvoyant import clairvoyant_gap
        kpis["gap_to_clairvoyant"] = clairvoyant_gap(sc, net, kpis)
        stages["clairvoyant_s"] = time.perf_counter() - t
    forget_runs()
    return RunResults(loaded=loaded, network=net, record=record, kpis=kpis, outputs=outputs,
                      baseline_record=base, constant_record=const, stages_s=stages)


def simulate(source: str | Path | LoadedScenario, out: str | Path | None = None, *,
             overrides: Mapping[str, Any] | None = None, csv: bool | None = None,
             report: bool | None = None, progress: Callable[[int, int], None] | None = None,
             on_stage: Stage | None = None, compare_clairvoyant: bool = False,
             controller: Any = None, startup_s: float | None = None
             ) -> tuple[RunResults, Path]:
    """:func:`run`, then its run directory (``out``, else the scenario's ``outputs.dir``, else
    ``runs/<name>``): the target is checked before any work. ``startup_s``: the caller's time
    before this call (s), the first entry of ``stages_s``."""
    t0 = time.perf_counter()
    stages: dict[str, float] = {} if startup_s is None else {"startup_s": float(startup_s)}
    loaded, net = load_checked(source, overrides)
    target = check_output_target(Path(out) if out is not None else default_run_dir(loaded))
    recover_target(target)      # a previous run left hidden by a killed commit comes back now
    stages["load_s"] = time.perf_counter() - t0
    res = _run_loaded(loaded, net, stages, progress=progress, on_stage=on_stage,
                      compare_clairvoyant=compare_clairvoyant, controller=controller)
    _rest(stages, t0)
    res.overrides = dict(overrides or {})
    if on_stage is not None:
        on_stage("writing")
    return res, write_run_directory(res, target, csv=csv, report=report)


def default_run_dir(loaded: LoadedScenario) -> Path:
    sc = loaded.scenario
    return Path(sc.outputs.dir) if sc.outputs.dir else Path("runs") / loaded.name
