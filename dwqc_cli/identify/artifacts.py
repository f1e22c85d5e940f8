"""Identification artifacts, the on-disk cache, and the scenario-level entry points.

Layout of an identification directory (``dwqc identify --out DIR`` or the cache entry)::

    DIR/models/<state>.npz, <state>.json   StateModel.save (arrays / metadata)
    DIR/fit.json                           validation metrics per state and node, impact coeffs
    DIR/manifest.json                      versions, input hashes, settings, time per state
    DIR/plots/*.png                        (--out only) bounds over hour [10, 11], validation

The cache lives in ``.dwqc-cache/identify/<key>/`` beside the scenario file; ``key`` is a hash
of the .inp sha256, everything in the scenario that shapes the plant model (boosters, monitored
nodes, time, plant faults, quality, uncertainty, prediction horizon), the settings and the dwqc
version. Models and fit.json are byte-for-byte deterministic for given inputs and seed.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

from dwqc_cli import __version__
from dwqc_cli.config import LoadedScenario
from dwqc_cli.config.models import PLANT_FAULTS
from dwqc_cli.identify.model import StateModel
from dwqc_cli.sources import sources_sha256
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

from dwqc_cli.identify.experiments import _run_one, default_workers
from dwqc_cli.identify.pipeline import (Settings, StateResult, fit_state, horizon_of,
                                        identify_state, prepare_state, state_faults)
from dwqc_cli.plant import Network, epanet_version, read_network

CACHE_DIR = ".dwqc-cache"


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_+." else "_" for c in name)


def code_sha256() -> str:
    """Hash of the sources that make a model (identification, partition and hydraulics)."""
    return sources_sha256("identify", "partition", "hydraulics")


def cache_key(loaded: LoadedScenario, net: Network, settings: Settings) -> str:
    sc = loaded.scenario
    relevant = {
        "inp_sha256": net.sha256, "dwqc_version": __version__, "code_sha256": _CODE_SHA,
        "boosters": [b.model_dump(mode="json") for b in sc.boosters],
        "monitored": sc.monitored_ids, "time": sc.time.model_dump(mode="json"),
        "faults": [f.model_dump(mode="json") for f in sc.faults if f.type in PLANT_FAULTS],
        "quality": sc.quality.model_dump(mode="json") if sc.quality else None,
        "uncertainty": sc.uncertainty.model_dump(mode="json"),
        "horizon_s": horizon_of(sc, settings), "settings": settings.key()}
    return hashlib.sha256(json.dumps(relevant, sort_keys=True).encode()).hexdigest()[:20]


_CODE_SHA = code_sha256()


def _dump(obj) -> str:
    return json.dumps(obj, indent=2, sort_keys=True) + "\n"


def write_results(out: Path, loaded: LoadedScenario, net: Network, settings: Settings,
                  results: list[StateResult], wall_s: float, plots: bool = False) -> None:
    from dwqc_cli.results.rundir import atomic_write_text
    out = Path(out)
    (out / "models").mkdir(parents=True, exist_ok=True)
    for r in results:
        r.model.save(out / "models" / _safe(r.model.state))
    fit = {"scenario": loaded.name, "dwqc_version": __version__,
           "states": {r.model.state: r.fit for r in results}}
    atomic_write_text(out / "fit.json", _dump(fit))
    manifest = {"dwqc_version": __version__, "epanet_version": epanet_version(),
                "inputs": {**loaded.hashes, str(net.path): net.sha256},
                "cache_key": cache_key(loaded, net, settings), "settings": settings.key(),
                "states": [r.model.state for r in results],
                "time_per_state_s": {r.model.state: r.timings for r in results},
                "wall_s": wall_s}
    atomic_write_text(out / "manifest.json", _dump(manifest))
    if plots:
        from dwqc_cli.identify.plots import write_plots
        write_plots(out / "plots", results)


def load_models(directory: Path) -> dict[str, StateModel] | None:
    directory = Path(directory)
    man = directory / "manifest.json"
    if not man.is_file():
        return None
    states = json.loads(man.read_text())["states"]
    try:
        return {s: StateModel.load(directory / "models" / _safe(s)) for s in states}
    except (OSError, KeyError, ValueError):
        return None


def identify_all(loaded: LoadedScenario, net: Network | None = None,
                 settings: Settings | None = None) -> tuple[list[StateResult], float]:
    """Identify every operational state. The states are pipelined over one process pool: while
    the EPANET experiments of a state run on the workers, the main process builds the next
    state's structure, then fits the finished states."""
    net = net or read_network(loaded.scenario.network)
    settings = settings or Settings()
    t0 = time.perf_counter()
    sc = loaded.scenario
    states = state_faults(sc)
    workers = default_workers() if settings.workers is None else settings.workers
    if workers <= 1:
        res = [identify_state(sc, net, name, faults, settings) for name, faults in states]
        return res, time.perf_counter() - t0
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    out = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
        pending = []
        for name, faults in states:
            t_s = time.perf_counter()
            prep = prepare_state(sc, net, name, faults, settings)
            t_sub = time.perf_counter()
            futs = [ex.submit(_run_one, (s, net, u)) for s, u in zip(prep.scenarios, prep.inputs)]
            pending.append((prep, futs, t_s, t_sub))
        for prep, futs, t_s, t_sub in pending:
            results = [f.result() for f in futs]
            # wall time from submission until this state's last experiment finished (the
            # states' experiments overlap on the pool)
            prep.timings["experiments_s"] = time.perf_counter() - t_sub
            out.append(fit_state(sc, net, prep, results, settings, t_s))
    return out, time.perf_counter() - t0


def cache_dir(loaded: LoadedScenario, net: Network, settings: Settings) -> Path:
    return Path(loaded.path).resolve().parent / CACHE_DIR / "identify" / cache_key(loaded, net,
                                                                                   settings)


def models_for(loaded: LoadedScenario, network: Network | None = None,
               settings: Settings | None = None) -> dict[str, StateModel]:
    """Models of every operational state of ``loaded`` ({state name: StateModel}), from the
    on-disk cache when nothing changed, else identified now and cached."""
    net = network or read_network(loaded.scenario.network)
    settings = settings or Settings()
    d = cache_dir(loaded, net, settings)
    got = load_models(d)
    if got is not None:
        return got
    results, wall = identify_all(loaded, net, settings)
    write_results(d, loaded, net, settings, results, wall)
    return {r.model.state: r.model for r in results}
