"""Open-loop schedules on the scenario's own plant and its booster responses (EPANET itself).

:func:`run_schedule` plays a booster schedule (one value per booster and control step) on the
plant exactly as the closed loop does (:class:`~dwqc_cli.plant.EpanetPlant`: the scenario's
faults, the uncertainty realisation, booster failures, the chlorine set-up) and records the true
chlorine at chosen nodes, the outlet at every booster and the mass each booster injected.

:func:`booster_responses` measures the plant's response to each booster's move, one EPANET run
per (booster, move block) plus a base run: with y0 the base run and y_bj the run whose booster b
is raised by ``delta_b`` over move block j,

    y(u) ~= y0 + sum_bj G[:, :, bj] (v_bj - v0_bj),    G[:, :, bj] = (y_bj - y0) / delta_b,

and likewise for the mass injected (all boosters together, so that a raised upstream booster
that lowers a downstream SETPOINT booster's dose is counted). The map is exact (up to EPANET's
quality tolerance) for FLOWPACED and MASS boosters with first-order decay: EPANET's quality is
affine in such sources. A SETPOINT booster's outlet is max(setpoint, inflow): the responses are
those of the regime in which every SETPOINT booster is active (outlet = setpoint), the regime
the identification excites and the RFMPC keeps, so they are exact only while the schedule
keeps every SETPOINT booster at or above its inflow (see
:mod:`dwqc_cli.planning.clairvoyant`, which enforces that from replays).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.plant.epanet_plant import EpanetPlant
from dwqc_cli.plant.network import Network


@dataclass(frozen=True)
class FullRecord:
    """What a closed loop records besides a :class:`ScheduleRun`'s arrays: ``measured`` (K+1,
    M) the monitored sensors' readings, mg/L (sensor faults applied, NaN on dropout);
    ``quality`` (K+1, Q) chlorine at ``quality_nodes`` (:func:`recorded_nodes`), mg/L; ``flow``
    (K+1, L) true link flows, network flow units; ``pressure`` (K+1, N) true node pressures;
    ``events`` the fault switches; ``warnings`` EPANET's."""

    measured: np.ndarray
    quality: np.ndarray
    quality_nodes: tuple[str, ...]
    flow: np.ndarray
    pressure: np.ndarray
    events: list
    warnings: list


@dataclass(frozen=True)
class ScheduleRun:
    """One open-loop run: ``times`` (K+1,) s; ``chlorine`` (K+1, N) mg/L at ``nodes``;
    ``outlet`` (K+1, B) mg/L at the boosters' nodes; ``applied`` (K, B) what each booster
    applied over step k (after bounds and booster faults); ``mass_kg`` (B,) injected;
    ``full``: the rest of what a closed loop records (``run_schedule(..., full=True)``)."""

    times: np.ndarray
    nodes: tuple[str, ...]
    chlorine: np.ndarray
    outlet: np.ndarray
    applied: np.ndarray
    mass_kg: np.ndarray
    full: FullRecord | None = None


def recorded_nodes(scenario: Scenario, net: Network) -> list[int]:
    """Indices of the nodes whose chlorine a run records: every node with ``outputs.nodes:
    all``, else the monitored nodes and the boosters."""
    if scenario.outputs.nodes == "all":
        return list(range(net.n_nodes))
    ids = list(dict.fromkeys(scenario.monitored_ids + scenario.booster_ids))
    return [net.node_index(i) for i in ids]


# Full runs of one schedule on one plant, kept while a run's stages need them (the pipeline
# forgets them at its end): the constant-dosing yardstick and the plan's hold-the-initial-values
# replay are the same EPANET run on a fault-free scenario, and the after-loop reach check
# replays the constant schedule the yardstick already played.
_FULL_RUNS: dict[str, ScheduleRun] = {}
_KEEP = 2
# Runs recorded at the monitored nodes only (K x M: ~25 KB for 5 nodes over a day, 64 at most
# and 64 MB at most together), kept the same way, read-only: the plan's
# replays under the declared faults (dwqc_cli.planning.faults) include the faulted plant the
# after-loop reach check replays the same LP schedule on.
_RUNS: dict[str, ScheduleRun] = {}
_KEEP_SMALL = 64
_KEEP_SMALL_BYTES = 64 << 20
PLAYED: deque = deque(maxlen=1024)   # keys of the latest EPANET runs run_schedule made (tests)


def _plant_key(scenario: Scenario, network: Network, U: np.ndarray) -> str:
    import hashlib
    import os
    st = os.stat(network.path)
    plant = scenario.model_dump_json(include={"network", "time", "boosters", "monitored",
                                              "faults", "uncertainty", "quality", "outputs",
                                              "hydraulics"})
    if len(U) > 1 and np.all(U == U[0]):
        U = U[:1]                          # rows past the end repeat the last: one row says it
    h = hashlib.sha256(plant.encode())
    h.update(f"{network.path}|{st.st_size}|{st.st_mtime_ns}".encode())
    h.update(np.ascontiguousarray(U, dtype=float).tobytes())
    return h.hexdigest()


def forget_runs() -> None:
    """Drop the kept runs (end of a pipeline run)."""
    _FULL_RUNS.clear()
    _RUNS.clear()


def run_schedule(scenario: Scenario, network: Network, schedule: np.ndarray,
                 nodes: list[str] | None = None, full: bool = False) -> ScheduleRun:
    """Play ``schedule`` ((K, B): booster values per control step, mg/L, MASS mg/min, scenario
    booster order; rows past its end repeat the last) on the scenario's plant. ``nodes``:
    where chlorine is recorded (default the monitored nodes); ``full``: record what a closed
    loop does too (:class:`FullRecord`). A run recorded at the monitored nodes is kept for the
    rest of the pipeline's run (:func:`forget_runs`), so that playing the same schedule on the
    same plant again there is not another EPANET run."""
    mon = list(scenario.monitored_ids)
    nodes = list(nodes if nodes is not None else mon)
    U = np.atleast_2d(np.asarray(schedule, dtype=float))
    key = _plant_key(scenario, network, U)
    kept = _FULL_RUNS.get(key) or (None if full else _RUNS.get(key))
    if kept is not None and nodes == mon:
        return kept
    PLAYED.append(key)
    run = _play(scenario, network, U, nodes, full)
    if nodes == mon and full:
        while len(_FULL_RUNS) >= _KEEP:
            _FULL_RUNS.pop(next(iter(_FULL_RUNS)))
        _FULL_RUNS[key] = run
    elif nodes == mon:                  # kept read-only: every caller gets the same arrays
        for a in (run.times, run.chlorine, run.outlet, run.applied, run.mass_kg):
            if isinstance(a, np.ndarray):
                a.setflags(write=False)
        while _RUNS and (len(_RUNS) >= _KEEP_SMALL or sum(
                r.chlorine.nbytes + r.outlet.nbytes for r in _RUNS.values())
                >= _KEEP_SMALL_BYTES):
            _RUNS.pop(next(iter(_RUNS)))
        _RUNS[key] = run
    return run


def _play(scenario: Scenario, network: Network, U: np.ndarray, nodes: list[str],
          full: bool) -> ScheduleRun:
    idx = np.array([network.node_index(n) for n in nodes], dtype=np.int64)
    qn = recorded_nodes(scenario, network) if full else []
    with EpanetPlant(scenario, network, drive_boosters=True, record_warnings=full) as plant:
        K = plant.n_steps
        bidx = plant.booster_idx
        times = np.zeros(K + 1)
        y = np.full((K + 1, idx.size), np.nan)
        out = np.full((K + 1, bidx.size), np.nan)
        applied = np.full((K, bidx.size), np.nan)
        extra = ({"measured": np.full((K + 1, len(scenario.monitored)), np.nan),
                  "quality": np.full((K + 1, len(qn)), np.nan),
                  "flow": np.full((K + 1, network.n_links), np.nan),
                  "pressure": np.full((K + 1, network.n_nodes), np.nan)} if full else None)
        meas = plant.reset()
        k = 0
        while True:
            times[k] = meas.time_s
            y[k] = meas.node_quality[idx]
            out[k] = meas.node_quality[bidx]
            if extra is not None:
                extra["measured"][k], extra["quality"][k] = meas.chlorine, meas.node_quality[qn]
                extra["flow"][k], extra["pressure"][k] = meas.flow_true, meas.pressure_true
            if k >= K or plant.finished:
                break
            meas = plant.step(U[min(k, len(U) - 1)])
            applied[k] = meas.injection
            k += 1
        mass = plant.injected_mass_kg()
        rec = None
        if extra is not None:
            n = k + 1
            rec = FullRecord(**{a: v[:n] for a, v in extra.items()},
                             quality_nodes=tuple(network.node_ids[i] for i in qn),
                             events=list(plant.switch.events), warnings=list(plant.warnings))
    n = k + 1
    return ScheduleRun(times=times[:n], nodes=tuple(nodes), chlorine=y[:n], outlet=out[:n],
                       applied=applied[:k], mass_kg=mass, full=rec)


@dataclass(frozen=True)
class BoosterResponses:
    """The plant's responses to booster moves (module docstring). ``block_of`` (K,): move block
    of each control step; column bj = j * B + b (block-major); ``v0`` (J*B,) the base values;
    ``G`` (K+1, N, J*B) mg/L per unit of move; ``mass_per_unit`` (J*B,) kg per unit of move
    (all boosters' mass together); ``delta`` (B,) the move amplitudes used."""

    base: ScheduleRun
    block_of: np.ndarray
    v0: np.ndarray
    G: np.ndarray
    mass_per_unit: np.ndarray
    delta: np.ndarray

    @property
    def n_blocks(self) -> int:
        return int(self.block_of.max()) + 1 if self.block_of.size else 0

    def schedule(self, v: np.ndarray) -> np.ndarray:
        """(K, B) per-step schedule of block values ``v`` (J*B,)."""
        B = self.delta.size
        return np.asarray(v, float).reshape(-1, B)[self.block_of]

    def predict(self, v: np.ndarray) -> np.ndarray:
        """(K+1, N) chlorine the affine map predicts for block values ``v`` (J*B,)."""
        return self.base.chlorine + self.G @ (np.asarray(v, float) - self.v0)

    def predicted_mass_kg(self, v: np.ndarray) -> float:
        return float(self.base.mass_kg.sum() + self.mass_per_unit @ (np.asarray(v, float) - self.v0))


def move_amplitudes(scenario: Scenario, base: np.ndarray) -> np.ndarray:
    """Move per booster: SETPOINT +0.2 mg/L (a raise keeps an active booster active; -0.2 where
    the bound is too close), FLOWPACED/MASS half their range (affine: any size, larger is
    further above EPANET's quality tolerance)."""
    out = np.zeros(len(scenario.boosters))
    for k, b in enumerate(scenario.boosters):
        span = b.u_max - b.u_min
        d = min(0.2, span) if b.type == "SETPOINT" else 0.5 * span
        out[k] = d if base[k] + d <= b.u_max + 1e-12 else -min(d, base[k] - b.u_min)
    return out


def booster_responses(scenario: Scenario, network: Network, base: np.ndarray,
                      block_steps: int, nodes: list[str] | None = None,
                      workers: int | None = None) -> BoosterResponses:
    """1 + B * J EPANET runs (J = ceil(K / block_steps) move blocks) of the scenario's plant
    around the constant schedule ``base`` (B,). ``workers`` > 1 spreads them over processes."""
    B = len(scenario.boosters)
    base = np.asarray(base, dtype=float)
    base_run = run_schedule(scenario, network, np.tile(base, (1, 1)), nodes)
    K = base_run.applied.shape[0]
    m = max(1, int(block_steps))
    block_of = np.arange(K) // m
    J = int(block_of.max()) + 1 if K else 0
    delta = move_amplitudes(scenario, base)
    jobs = [(j, b) for j in range(J) for b in range(B)]
    schedules = []
    for j, b in jobs:
        U = np.tile(base, (K, 1))
        U[block_of == j, b] += delta[b]
        schedules.append(U)
    runs = _run_many(scenario, network, schedules, list(base_run.nodes), workers)
    G = np.zeros(base_run.chlorine.shape + (J * B,))
    mass = np.zeros(J * B)
    for (j, b), r in zip(jobs, runs):
        if abs(delta[b]) < 1e-12:
            continue
        G[:, :, j * B + b] = (r.chlorine - base_run.chlorine) / delta[b]
        mass[j * B + b] = (r.mass_kg.sum() - base_run.mass_kg.sum()) / delta[b]
    return BoosterResponses(base=base_run, block_of=block_of, v0=np.tile(base, J), G=G,
                            mass_per_unit=mass, delta=delta)


def _run_one(args) -> ScheduleRun:
    scenario, network, U, nodes = args
    return run_schedule(scenario, network, U, nodes)


def _run_many(scenario, network, schedules, nodes, workers) -> list[ScheduleRun]:
    if not workers or workers <= 1 or len(schedules) < 8:
        return [run_schedule(scenario, network, U, nodes) for U in schedules]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        return list(ex.map(_run_one, [(scenario, network, U, nodes) for U in schedules],
                           chunksize=max(1, len(schedules) // (4 * workers))))
