"""Identification artifacts, the on-disk cache, and the scenario-level entry points.

Layout of an identification directory (``dwqc identify --out DIR`` or the cache entry)::

    DIR/models/<state>.npz, <state>.json   StateModel.save (arrays / metadata)
    DIR/fit.json                           validation metrics per state and node, impact coeffs
    DIR/manifest.json                      versions, input hashes, settings, time per state
    DIR/plots/*.png                        (--out only) bounds over hour [10, 11], validation
    DIR/.dwqc-entry.json                   sha256 of every file and the cache key (written last)

The cache lives in ``.dwqc-cache/identify/<key>/`` beside the scenario file; ``key`` is a hash
of the .inp sha256, everything in the scenario that shapes the plant model (boosters, monitored
nodes, time, plant faults, quality, prediction horizon; the uncertainty section only when the
experiments run under it, ``identification.uncertainty: true``: otherwise they run on the nominal
plant and every Monte-Carlo seed shares one entry), the settings, the dwqc
version and the sources of identify/, partition/, hydraulics/ and plant/. An entry is verified
on every read (:mod:`dwqc_cli.io.cache`); a corrupt or foreign one is discarded with a notice and
identified again. Models and fit.json are byte-for-byte deterministic for given inputs and seed.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

from dwqc_cli._version import __version__
from dwqc_cli.config import LoadedScenario
from dwqc_cli.config.models import PLANT_FAULTS
from dwqc_cli.identify.model import StateModel
from dwqc_cli.io import check_output_target
from dwqc_cli.io.jsonsafe import strict_json
from dwqc_cli.io.safefile import read_capped
from dwqc_cli.io.cache import (ENTRY, CacheNotice, check_entry, discard, make_key, put_entry,
                               seal)
from dwqc_cli.sources import sources_sha256

from dwqc_cli.identify.experiments import (ExperimentBatch, SharedHydraulics, default_workers,
                                          experiment_pool)
from dwqc_cli.identify.pipeline import (Settings, StateResult, fit_state, horizon_of,
                                        hydraulics_scenario, identify_state, prepare_state,
                                        state_faults)
from dwqc_cli.plant import Network, epanet_version, read_network

CACHE_DIR = ".dwqc-cache"


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_+." else "_" for c in name)


def code_sha256() -> str:
    """Hash of the sources that make a model (identification, partition, hydraulics and the
    EPANET plant that runs the experiments)."""
    return sources_sha256("identify", "partition", "hydraulics", "plant")


def cache_key(loaded: LoadedScenario, net: Network, settings: Settings) -> str:
    sc = loaded.scenario
    relevant = {
        "kind": "identify",
        "inp_sha256": net.sha256, "dwqc_version": __version__, "code_sha256": _CODE_SHA,
        "boosters": [b.model_dump(mode="json") for b in sc.boosters],
        "monitored": sc.monitored_ids, "time": sc.time.model_dump(mode="json"),
        "faults": [f.model_dump(mode="json") for f in sc.faults if f.type in PLANT_FAULTS],
        "quality": sc.quality.model_dump(mode="json") if sc.quality else None,
        # the experiments see the uncertainty only with settings.uncertainty (prepare_state
        # zeroes it otherwise): a Monte-Carlo seed must not force a new identification
        "uncertainty": (sc.uncertainty.model_dump(mode="json")
                        if settings.uncertainty and sc.uncertainty.active else None),
        "horizon_s": horizon_of(sc, settings), "settings": settings.key()}
    if sc.hydraulics.demand_model != "DDA":      # (DDA: the keys of before)
        relevant["hydraulics"] = sc.hydraulics.model_dump(mode="json")
    return make_key(relevant)


_CODE_SHA = code_sha256()


def _dump(obj) -> str:
    return strict_json(obj, indent=2, sort_keys=True) + "\n"


def write_results(out: Path, loaded: LoadedScenario, net: Network, settings: Settings,
                  results: list[StateResult], wall_s: float, plots: bool = False) -> None:
    from dwqc_cli.io import atomic_write_text
    out = check_identify_out(out)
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
    seal(out, manifest["cache_key"])       # every file's hash: verified when read back


MAX_META_BYTES = 16 << 20
"""Largest manifest or entry file of an identification directory read before its check."""


def check_identify_out(out: str | Path) -> Path:
    """The absolute ``out`` if identification results may be written there (new, empty, or an
    identification directory), else :class:`~dwqc_cli.errors.ScenarioError` with the fix."""
    return check_output_target(out, owned=is_identification_dir, marker=ENTRY,
                               what="identification")


def is_identification_dir(directory: Path) -> bool:
    """True for a directory dwqc wrote identification results into (its entry file, or an
    older one's manifest.json with a cache key): only such a directory (or an empty or new
    one) is written into."""
    d = Path(directory)
    if (d / ENTRY).is_file():
        return True
    try:
        return "cache_key" in json.loads(read_capped(d / "manifest.json", MAX_META_BYTES))
    except (OSError, ValueError, TypeError):
        return False


def _in_cache(directory: Path) -> bool:
    return directory.parent.name == "identify" and directory.parent.parent.name == CACHE_DIR


def load_models(directory: Path) -> dict[str, StateModel] | None:
    """The models of an identification directory, or None when it is absent, partial, corrupt
    or foreign. Every file is checked against the hashes its entry lists, under the key the
    directory is named by (a cache entry) or the one it records (an ``--out`` directory). A bad
    cache entry is discarded with a one-line notice (the caller rebuilds it); a bad ``--out``
    directory is only reported, never removed."""
    directory = Path(directory)
    if not directory.exists() and not directory.is_symlink():
        return None
    cached = _in_cache(directory)
    key = directory.name if cached else _recorded_key(directory)
    reason = check_entry(directory, key) if key else "has no readable entry"
    models = None
    if reason is None:
        try:
            states = json.loads((directory / "manifest.json").read_text(encoding="utf-8"))["states"]
            models = {s: StateModel.load(directory / "models" / _safe(s)) for s in states}
        except Exception as exc:  # noqa: BLE001 - anything unreadable is a bad entry, not fatal
            reason = f"cannot be read ({type(exc).__name__})"
    if reason is None:
        return models
    if cached:
        discard(directory, reason)
    else:
        warnings.warn(CacheNotice(f"identification directory {directory} {reason}: not used"),
                      stacklevel=2)
    return None


def _recorded_key(directory: Path) -> str | None:
    try:
        key = json.loads(read_capped(directory / ENTRY, MAX_META_BYTES)).get("key")
    except (OSError, ValueError, AttributeError):
        return None
    return key if isinstance(key, str) else None


def identify_all(loaded: LoadedScenario, net: Network | None = None,
                 settings: Settings | None = None) -> tuple[list[StateResult], float]:
    """Identify every operational state. The states are pipelined over one process pool: each
    state's hydraulics start first, the structures of the states after the first are built on
    the pool while this process builds the first's, and while the EPANET experiments of a
    state run on the workers this process fits the finished states."""
    net = net or read_network(loaded.scenario.network)
    settings = settings or Settings()
    t0 = time.perf_counter()
    sc = loaded.scenario
    states = state_faults(sc)
    workers = default_workers() if settings.workers is None else settings.workers
    if workers <= 1:
        res = [identify_state(sc, net, name, faults, settings) for name, faults in states]
        return res, time.perf_counter() - t0
    out = []
    with experiment_pool(workers) as ex:      # workers end with this process
        hyd = []
        for name, faults in states:     # the hydraulics first: they need no structure
            got = hydraulics_scenario(sc, net, faults, settings)
            hyd.append(SharedHydraulics(ex, got[0], net, got[1], len(sc.boosters))
                       if got is not None else None)
        early = [None] + [ex.submit(prepare_state, sc, net, name, faults, settings)
                          for name, faults in states[1:]]
        pending = []
        try:
            for (name, faults), h, fut in zip(states, hyd, early):
                t_s = time.perf_counter()
                prep = prepare_state(sc, net, name, faults, settings) if fut is None \
                    else fut.result()
                t_sub = time.perf_counter()
                batch = ExperimentBatch(ex, prep.scenarios, net, prep.inputs, hydraulics=h)
                pending.append((prep, batch, t_s, t_sub))
        finally:
            for h, fut in zip(hyd[len(pending):], early[len(pending):]):
                if h is not None:
                    h.cancel()
                if fut is not None:
                    fut.cancel()
        for prep, batch, t_s, t_sub in pending:
            results = batch.results()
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
    put_entry(d, cache_key(loaded, net, settings),
              lambda staging: write_results(staging, loaded, net, settings, results, wall))
    return {r.model.state: r.model for r in results}
