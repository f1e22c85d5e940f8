"""Operational states and their cached predicted hydraulics."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from dwqc_cli.config.checks import resolved_duration
from dwqc_cli.config.loader import LoadedScenario
from dwqc_cli.config.models import (PLANT_FAULTS, BoosterFailure, PipeBreak, PipeLeak,
                                    PumpFailure, Quality, Scenario, ValveFault)
from dwqc_cli.config.units import active_between
from dwqc_cli.errors import PlantError
from dwqc_cli.plant import HydraulicRecord, Network, read_network, simulate_hydraulics

PlantFault = PipeBreak | PipeLeak | ValveFault | PumpFailure

_CACHE: dict[str, "OperationalState"] = {}
_CACHE_MAX = 64


@dataclass(frozen=True, eq=False)
class OperationalState:
    """One operational state: a set of plant faults held on over ``[0, duration_s]``.

    ``record`` holds EPANET's hydraulics per hydraulic step (flows + from a link's start node to
    its end node, in the network's flow units). ``isolated[t, i]`` is True where node i has no
    path through open links to any reservoir or tank during hydraulic step t (EPANET then reports
    flows that carry no water from a source; path analysis treats them as zero).
    ``error`` is set (and ``record`` is None) when EPANET cannot balance the hydraulics."""

    name: str
    active_faults: tuple[str, ...]
    faults: tuple[Any, ...]
    record: HydraulicRecord | None
    key: str
    duration_s: float
    control_step_s: float
    quality: Quality | None = None
    isolated: np.ndarray | None = None
    disconnected: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    error: str | None = None
    booster_failures: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.error is None and self.record is not None

    @property
    def is_normal(self) -> bool:
        return not self.active_faults


def clear_cache() -> None:
    """Forget every cached state's hydraulics."""
    _CACHE.clear()


def _fault_key(faults: list[Any]) -> str:
    items = sorted(json.dumps(f.model_dump(mode="json", exclude={"start", "end"}), sort_keys=True)
                   for f in faults)
    return json.dumps(items)


def _quality_key(q: Quality | None) -> str:
    return json.dumps(q.model_dump(mode="json"), sort_keys=True) if q is not None else "null"


def isolated_nodes(network: Network, status: np.ndarray) -> np.ndarray:
    """(T, N) bool: nodes cut off from every reservoir and tank by closed links, per step."""
    # here, not at import (scipy.sparse.csgraph pulls in scipy.linalg: ~0.1 s a warm run)
    from scipy.sparse.csgraph import connected_components

    t_count = status.shape[0]
    out = np.zeros((t_count, network.n_nodes), dtype=bool)
    supply = np.array([t in ("reservoir", "tank") for t in network.node_types])
    a, b = network.link_nodes[:, 0], network.link_nodes[:, 1]
    seen: dict[bytes, np.ndarray] = {}
    for t in range(t_count):
        open_ = status[t] > 0
        key = np.packbits(open_).tobytes()
        if key not in seen:
            g = sp.coo_matrix((np.ones(open_.sum()), (a[open_], b[open_])),
                              shape=(network.n_nodes, network.n_nodes))
            _, lab = connected_components(g, directed=False)
            fed = np.zeros(lab.max() + 1, dtype=bool)
            fed[lab[supply]] = True
            seen[key] = ~fed[lab]
        out[t] = seen[key]
    return out


def _demand_key(scenario: Scenario | None) -> list[str]:
    """The demand model in a state's key, only when it is not the .inp's (DDA)."""
    h = getattr(scenario, "hydraulics", None)
    return [repr(sorted(h.model_dump().items()))] if h is not None and h.demand_model != "DDA" else []


def state_hydraulics(network: Network, faults: list[Any], *, duration_s: float,
                     control_step_s: float, scenario: Scenario | None = None,
                     name: str | None = None, booster_failures: tuple[str, ...] = ()
                     ) -> OperationalState:
    """EPANET hydraulics of ``network`` with ``faults`` (plant faults) held on for the whole
    horizon; cached. An EPANET failure gives a state with ``error`` set, never an exception."""
    plant = [f for f in faults if f.type in PLANT_FAULTS]
    quality = scenario.quality if scenario is not None else None
    key = hashlib.sha256("|".join([network.sha256, _fault_key(plant), f"{duration_s:.3f}",
                                   f"{control_step_s:.3f}", _quality_key(quality)]
                                  + _demand_key(scenario)).encode()
                         ).hexdigest()[:20]
    ids = tuple(sorted(f.id for f in plant))
    label = name or ("+".join(ids) if ids else "normal")
    cached = _CACHE.get(key)
    if cached is not None:
        if cached.name == label and cached.booster_failures == booster_failures:
            return cached
        return OperationalState(**{**cached.__dict__, "name": label,
                                   "booster_failures": booster_failures})
    try:
        rec = simulate_hydraulics(network.path, plant, duration_s=duration_s,
                                  control_step_s=control_step_s, scenario=scenario,
                                  network=network, hold=True)
    except PlantError as exc:
        return OperationalState(name=label, active_faults=ids, faults=tuple(plant), record=None,
                                key=key, duration_s=duration_s, control_step_s=control_step_s,
                                quality=quality, error=exc.one_line(),
                                booster_failures=booster_failures)
    iso = isolated_nodes(network, rec.status)
    warn = list(rec.warnings)
    disc = tuple(network.node_ids[i] for i in np.nonzero(iso.any(axis=0))[0])
    if disc:
        warn.append(f"nodes cut off from every source: {', '.join(disc[:20])}"
                    + (" ..." if len(disc) > 20 else ""))
    st = OperationalState(name=label, active_faults=ids, faults=tuple(plant), record=rec, key=key,
                          duration_s=duration_s, control_step_s=control_step_s, quality=quality,
                          isolated=iso, disconnected=disc, warnings=tuple(warn),
                          booster_failures=booster_failures)
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = st
    return st


def fault_groups(faults: list[Any]) -> list[tuple[Any, ...]]:
    """Single faults, then every distinct set of >= 2 faults active together at some time."""
    singles = [(f,) for f in faults]
    times = sorted({f.start for f in faults})
    groups: list[tuple[Any, ...]] = []
    seen: set[tuple[str, ...]] = set()
    for t in times:
        on = tuple(f for f in faults if active_between(f.start, f.end, t))
        ids = tuple(sorted(f.id for f in on))
        if len(on) >= 2 and ids not in seen:
            seen.add(ids)
            groups.append(on)
    return singles + groups


def operational_states(loaded: LoadedScenario | Scenario, network: Network | None = None, *,
                       duration_s: float | None = None) -> list[OperationalState]:
    """Every operational state a scenario implies: ``normal`` first, then each plant fault alone
    (named by its id), then each set of plant faults that overlap in time (ids joined by '+').
    A ``booster_failure`` fault gives a state with normal hydraulics whose ``booster_failures``
    names the booster that cannot inject. ``duration_s`` defaults to the scenario's duration
    (pass run + prediction horizon if kernels must reach past the run)."""
    sc = loaded.scenario if isinstance(loaded, LoadedScenario) else loaded
    net = network or read_network(sc.network)
    dur = float(duration_s if duration_s is not None else resolved_duration(sc, net))
    dt = float(sc.time.control_step)
    plant = [f for f in sc.faults if f.type in PLANT_FAULTS]
    out = [state_hydraulics(net, [], duration_s=dur, control_step_s=dt, scenario=sc,
                            name="normal")]
    for group in fault_groups(plant):
        out.append(state_hydraulics(net, list(group), duration_s=dur, control_step_s=dt,
                                    scenario=sc))
    for f in sc.faults:
        if isinstance(f, BoosterFailure):
            st = state_hydraulics(net, [], duration_s=dur, control_step_s=dt, scenario=sc,
                                  name=f.id, booster_failures=(f.node,))
            out.append(replace(st, active_faults=(f.id,), faults=(f,)))
    return out
