"""Experiment design (thesis 3.8) and the parallel EPANET experiment runner.

Design, per operational state and SETPOINT semantics (outlet = max(u, inflow)):

* **Ladder levels.** A SETPOINT booster is linear only while active (u >= inflow). The
  booster-to-booster graph of the structure (inflow terms) orders the boosters; each booster gets
  a band [lo_b, hi_b] whose low level lies above the largest inflow its upstream boosters (at
  their high levels, priors as gains, plus the uncontrolled sources) can deliver, plus a margin.
  Boosters fed only by reservoirs/tanks get a low band, their downstream boosters higher ones.
* **Random binary sequences** between lo_b and hi_b, a new draw every ``hold_steps`` control
  steps, independent across boosters and experiments (seeded: experiment e uses
  ``SeedSequence([seed, e])``).
* **Pass-through blocks** (inflow experiments only, by default). Boosters with upstream boosters
  are set to 0 (pass-through, outlet = inflow) in blocks -- ``pass_pattern='alternate'``: in
  every block half of the experiments pass each booster, so every step has inflow
  observations; 'random': with probability ``pass_prob``. Then the node's quality *is* its
  inflow, which identifies the inflow model. The *output* experiments have no pass-through
  blocks: every SETPOINT booster stays active on its ladder level, the regime the MPC keeps.
* **Upstream held during pass-through.** While booster r passes its inflow on, every booster
  upstream of it (transitively, from the inflow structure) holds its value from ``lead_r`` steps
  before the block (the inflow's delay span) to the block's end. The inflow then varies only
  with the hydraulics inside each control step, so the outlet sampled at t_k+1 is the outlet
  over the whole step — what a per-step model can represent. (A random switch upstream would
  arrive part-way through a step and the sampled outlet would be wrong by up to the jump.)
  Closed loop has the same property: MPC moves are small and smooth.
* **Regime experiments** (:func:`regime_design`). The ladder keeps every SETPOINT booster
  active, so where its upstream boosters' water arrives high its levels sit above the level it
  will run at (a generated scenario's best constant, the boosters' ``initial``): on a
  37-junction network two boosters were excited only at 0.425-0.5 mg/L while the best constant
  runs them at 0.4, half of the time passing their inflow. Where a booster's operating level lies
  outside its ladder band, a few extra experiments put every booster on a slow random binary
  sequence (4 h holds by default: closed-loop moves are slow) between that level -/+
  amplitude/2 (no pass-through blocks, boosters active or not as in closed loop); the output
  rows are fitted on them too (measured outlets as regressors) and fit.json's ``regime_fit``
  checks the model against EPANET at the constant levels. Off by default
  (``identification.n_regime_experiments``): on 19 generated scenarios it brought the model's
  RMSE at the best constant down (e.g. 0.025 -> 0.006 mg/L) but not the closed loop's in-band
  share (benchmarks/README.md).
* Optionally each experiment runs under its own draw of the scenario's uncertainty (demand noise,
  bulk/wall perturbation: ``uncertainty.seed + 1000 + e``).

Experiments are independent EPANET runs; :func:`run_experiments` spreads them over processes
(:class:`ExperimentBatch`: on one hydraulic solution, the first run's, where they share it).
"""

from __future__ import annotations

import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

import multiprocessing as mp
import numpy as np

from dwqc_cli.io.lifeline import die_with_parent
from dwqc_cli.config.models import Scenario


SELF_CAP = 0.9   # self share of a booster's inflow from which its design stays at its regime


@dataclass(frozen=True)
class Design:
    """Excitation design of one operational state. Levels in mg/L (doses for FLOWPACED)."""

    lo: np.ndarray
    hi: np.ndarray
    passes: np.ndarray           # (B,) bool: booster gets pass-through blocks
    hold_steps: int = 1
    pass_prob: float = 0.3
    pass_block_steps: int = 24
    upstream: np.ndarray | None = None     # (B, B) bool: upstream[r, b] b feeds r (closure)
    lead: np.ndarray | None = None         # (B,) int: steps to hold upstream before r passes
    pass_pattern: str = "random"           # 'random' (pass_prob) or 'alternate' (balanced)
    center: np.ndarray | None = None       # (B,) operating level the levels stay around, mg/L

    def to_dict(self) -> dict:
        return {"lo_mg_L": [round(float(x), 6) for x in self.lo],
                "hi_mg_L": [round(float(x), 6) for x in self.hi],
                "pass_through": [bool(x) for x in self.passes], "hold_steps": self.hold_steps,
                "pass_prob": self.pass_prob, "pass_block_steps": self.pass_block_steps,
                "upstream_held": None if self.upstream is None else
                [[int(x) for x in row] for row in self.upstream],
                "lead_steps": None if self.lead is None else [int(x) for x in self.lead],
                "pass_pattern": self.pass_pattern,
                "center_mg_L": None if self.center is None else
                [round(float(x), 6) for x in self.center]}


def ladder_levels(scenario: Scenario, inflow_terms: tuple[np.ndarray, ...], n_steps: int,
                  source_max: float, *, amplitude: float = 0.15, margin: float = 0.03,
                  base_low: float | None = None, center: np.ndarray | None = None,
                  cap: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, has_upstream) per booster from the inflow structure (k, row, b, d, prior).

    The maximum inflow of booster r is bounded by max_k sum_b prior(k, r, b) * hi_b +
    (1 - sum prior) * source_max; r's low level sits ``margin`` above it. That sum includes
    r's own outlet where it comes back to r's inlet (recirculation, e.g. flow reversals under
    a pipe break): lo_r >= (rest + s * amplitude + margin) / (1 - s) with s the self share.

    ``center`` (B,) mg/L, the operating level of each booster (see
    :func:`dwqc_cli.identify.regime.operating_levels`): a SETPOINT booster's low level is then
    at least ``center - amplitude/2``, and with ``cap`` at most ``center + amplitude/2`` (where
    the upstream boosters' water can exceed that, the booster passes its inflow on part of the
    time; the regressor is its measured outlet, but the max terms then decide the validation
    error: on the thesis benchmark node 9's RMSE goes 0.003 -> 0.027 mg/L, so ``cap`` is off by
    default). Without ``cap`` the same limit still applies to a booster
    whose own returned water makes up >= :data:`SELF_CAP` of its inflow at some step (a tank it
    refills): no level makes it active there, and the ladder would only drive it to u_max
    (Net3's booster at the river pump: 0.925-1.0 mg/L against an operating level of 0.4).
    Every level lies within [u_min, u_max] and lo <= hi (the amplitude shrinks to the bounds'
    span where that is smaller)."""
    B = len(scenario.boosters)
    umin = np.array([b.u_min for b in scenario.boosters])
    umax = np.array([b.u_max for b in scenario.boosters])
    sp_mask = np.array([b.type == "SETPOINT" for b in scenario.boosters])
    k, row, b, _d, prior = inflow_terms
    gain = np.zeros((n_steps, B, B))   # gain[k, row, b]
    np.add.at(gain, (k, row, b), prior)
    up = (gain.max(axis=0) > 0.02)
    # recirculation: r's own outlet water can come back to its inlet (flow reversals, loops,
    # e.g. under a pipe break); r is only active if u_r also exceeds that returned share
    selfg = np.clip(np.einsum("kbb->kb", gain), 0.0, 1.0)         # (n_steps, B)
    loops = selfg.max(axis=0) > 0.02
    np.fill_diagonal(up, False)
    lo0 = max(source_max + margin, 0.0) if base_low is None else base_low
    top = np.maximum(umin, umax - amplitude)                     # highest low level
    if center is None:
        floor_c, cap_c = np.full(B, -np.inf), np.full(B, np.inf)
    else:
        floor_c = np.asarray(center, float) - amplitude / 2
        cap_c = np.asarray(center, float) + amplitude / 2
        if not cap:
            # only where the ladder cannot make the booster active anyway: its own water
            # makes up >= SELF_CAP of its inflow at some step (need / (1 - s) unbounded)
            cap_c = np.where(selfg.max(axis=0) >= SELF_CAP, cap_c, np.inf)
    lo = np.where(sp_mask, np.maximum(umin, np.minimum(np.maximum(lo0, floor_c), cap_c)), umin)
    lo = np.minimum(lo, top)
    hi = np.minimum(lo + amplitude, umax)
    # relax to a fixed point in topological-ish order (cycles just saturate at u_max)
    for _ in range(B + 1):
        changed = False
        for r in range(B):
            if not sp_mask[r] or not (up[r].any() or loops[r]):
                continue
            g = gain[:, r, :].copy()
            tot = np.clip(g.sum(axis=1), 0, 1)
            g[:, r] = 0.0
            # lo_r >= others + (1 - tot) src + s (lo_r + amplitude) + margin, s: self share
            s = np.minimum(selfg[:, r], 0.9) if loops[r] else np.zeros(n_steps)
            need = (g @ hi + (1 - tot) * source_max + s * amplitude + margin) / (1.0 - s)
            new_lo = min(max(float(np.max(need)), umin[r]), umax[r] - amplitude / 2,
                         max(cap_c[r], umin[r]))
            if new_lo > lo[r] + 1e-9:
                lo[r] = new_lo
                hi[r] = min(new_lo + amplitude, umax[r])
                changed = True
        if not changed:
            break
    nonsp = ~sp_mask
    lo[nonsp], hi[nonsp] = umin[nonsp], np.minimum(umin[nonsp] + amplitude, umax[nonsp])
    return lo, hi, up.any(axis=1) & sp_mask


def regime_design(scenario: Scenario, design: Design, center: np.ndarray | None,
                  amplitude: float, hold_steps: int = 1, tol: float = 1e-3) -> Design | None:
    """The regime experiments' design, or None where the ladder already covers the regime.

    Parameters
    ----------
    scenario : Scenario
        Its boosters' ``initial`` (mg/L; a dose for FLOWPACED) is the operating level where
        given, else ``center``'s entry.
    design : Design
        The output (ladder) design; the regime design is returned only when some SETPOINT
        booster's operating level lies outside its [lo, hi] by more than ``tol`` mg/L.
    center : (B,) array or None
        Operating levels (mg/L) of the boosters without ``initial``
        (:func:`dwqc_cli.identify.regime.operating_levels`); None: those boosters keep their
        ladder band.
    amplitude : float
        Width of each booster's band (mg/L), centred on its operating level and shifted inside
        [u_min, u_max].
    hold_steps : int
        Control steps per random draw.

    Returns
    -------
    Design or None
        lo/hi per booster (mg/L), no pass-through blocks, ``center`` the operating levels."""
    B = len(scenario.boosters)
    umin = np.array([b.u_min for b in scenario.boosters], dtype=float)
    umax = np.array([b.u_max for b in scenario.boosters], dtype=float)
    sp_mask = np.array([b.type == "SETPOINT" for b in scenario.boosters])
    c = np.array([np.nan if b.initial is None else float(b.initial) for b in scenario.boosters])
    if center is not None:
        c = np.where(np.isnan(c), np.asarray(center, float), c)
    known = ~np.isnan(c)
    outside = known & sp_mask & ((c < design.lo - tol) | (c > design.hi + tol))
    if not outside.any():
        return None
    half = np.minimum(amplitude, umax - umin) / 2
    cc = np.clip(np.where(known, c, (design.lo + design.hi) / 2), umin + half, umax - half)
    lo = np.where(known, cc - half, design.lo)
    hi = np.where(known, cc + half, design.hi)
    return Design(lo=lo, hi=hi, passes=np.zeros(B, dtype=bool), hold_steps=hold_steps,
                  pass_prob=0.0, center=np.where(known, c, cc))


def make_inputs(design: Design, n_steps: int, seed: int, e: int) -> np.ndarray:
    """Input sequence (n_steps, B) of experiment ``e`` (deterministic for (seed, e))."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(e)]))
    B = design.lo.size
    n_draw = -(-n_steps // design.hold_steps)
    bits = rng.integers(0, 2, size=(n_draw, B)).astype(float)
    u = design.lo + bits * (design.hi - design.lo)
    u = np.repeat(u, design.hold_steps, axis=0)[:n_steps]
    nb = -(-n_steps // design.pass_block_steps)
    blocks = rng.random((nb, B)) < design.pass_prob
    if design.pass_pattern == "alternate":
        # balanced: in every block half of the experiments pass each booster (e, block, b parity)
        blocks = ((np.arange(nb)[:, None] + int(e) + np.arange(B)[None, :]) % 2) == 0
    blocks &= design.passes[None, :]
    L = design.pass_block_steps
    pas = np.repeat(blocks, L, axis=0)[:n_steps]
    if design.upstream is not None:
        hold = np.zeros((n_steps, B), dtype=bool)
        for bi, r in zip(*np.nonzero(blocks)):
            a = max(0, bi * L - int(design.lead[r]))
            hold[a:min(n_steps, (bi + 1) * L), design.upstream[r]] = True
        for k in np.nonzero(hold.any(axis=1))[0]:
            if k > 0:
                u[k, hold[k]] = u[k - 1, hold[k]]
    u[pas] = 0.0
    return u


def upstream_closure(inflow_terms: tuple[np.ndarray, ...], B: int, n_steps: int,
                     threshold: float = 5e-3, min_coef: float = 1e-3
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(upstream (B, B) bool transitive closure of 'b feeds r's inflow with a summed prior
    >= threshold', lead (B,) steps: the 99th percentile delay of r's inflow terms from other
    boosters plus those of r's upstream boosters, + 2)."""
    k, row, b, d, prior = inflow_terms
    gain = np.zeros((n_steps, B, B))
    np.add.at(gain, (k, row, b), prior)
    up = gain.max(axis=0) >= threshold
    np.fill_diagonal(up, False)
    cl = up.copy()
    for _ in range(B):
        cl = cl | ((cl.astype(int) @ cl.astype(int)) > 0)
    np.fill_diagonal(cl, False)
    D = np.zeros(B, dtype=np.int64)
    for r in range(B):
        m = (row == r) & (prior >= min_coef) & (b != r)
        if m.any():
            D[r] = int(np.percentile(d[m], 99))
    lead = np.array([D[r] + D[cl[r]].sum() + 2 for r in range(B)], dtype=np.int64)
    return cl, lead


@dataclass(frozen=True)
class ExperimentResult:
    """One EPANET experiment: inputs (K, B), node quality (K+1, n_nodes) at control times."""

    u: np.ndarray
    quality: np.ndarray
    warnings: int


def _drive(plant, u: np.ndarray) -> np.ndarray:
    m = plant.reset()
    q = np.empty((u.shape[0] + 1, plant.net.n_nodes))
    q[0] = m.node_quality
    for k in range(u.shape[0]):
        q[k + 1] = plant.step_quality(u[k])
    return q


def _run_one(args: tuple) -> ExperimentResult:
    """One experiment in the full plant: ``args`` (scenario, network, u[, path]); with a
    path, the run's hydraulics are written there (:mod:`dwqc_cli.plant.quality_run`)."""
    scenario, net, u, *save = args
    from dwqc_cli.plant import EpanetPlant
    from dwqc_cli.plant.quality_run import save_hydraulics
    with EpanetPlant(scenario, net, drive_boosters=True, record_warnings=True,
                     save_hydraulics=bool(save)) as plant:
        q = _drive(plant, u)
        nw = len(plant.warnings)
        if save:
            save_hydraulics(plant, save[0])
    return ExperimentResult(u=u, quality=q, warnings=nw)


def _run_quality(args: tuple) -> ExperimentResult:
    """One experiment on saved hydraulics: ``args`` (scenario, network, u, hydraulics file,
    the warnings of the run that wrote it: the same hydraulics warn the same)."""
    scenario, net, u, hyd, nw = args
    from dwqc_cli.plant.quality_run import QualityOnlyPlant
    with QualityOnlyPlant(scenario, net, hydraulics_file=hyd) as plant:
        q = _drive(plant, u)
    return ExperimentResult(u=u, quality=q, warnings=nw)


class SharedHydraulics:
    """One run that writes a state's hydraulics to a private file, started on ``pool`` before
    the experiments' inputs are known (the hydraulics do not depend on them: the identification
    can build its structure meanwhile). ``scenario``: the experiments' scenario (no demand
    noise); ``steps``/``n_boosters`` size the run's inputs (zeros: the boosters pass their
    inflow; its chlorine is not used). Handed to :class:`ExperimentBatch`, which removes the
    file; :meth:`cancel` removes it when no batch takes it."""

    def __init__(self, pool, scenario: Scenario, net, steps: int, n_boosters: int):
        from dwqc_cli.plant.quality_run import scratch_dir
        self.scenario = scenario
        self.dir = scratch_dir()
        self.path = self.dir / "run.hyd"
        self.future = pool.submit(_run_one, (scenario, net, np.zeros((steps, n_boosters)),
                                             self.path))

    def cancel(self) -> None:
        self.future.cancel()
        shutil.rmtree(self.dir, ignore_errors=True)


class ExperimentBatch:
    """The experiments of one state, started on ``pool`` (an executor; None: run here, now).

    When they share their hydraulics (:func:`~dwqc_cli.plant.quality_run.shares_hydraulics`:
    the identification experiments of a state differ only in the boosters' inputs) and run on
    a pool made by :func:`experiment_pool`, one run writes its hydraulics to a private file
    (``hydraulics``, a :class:`SharedHydraulics` started earlier; else the first experiment,
    run in full) and the others run EPANET's quality solver alone on it (half the time
    of a full run; chlorine within about 1e-7 mg/L of a full run's). Else every experiment
    runs in full. :meth:`results` waits for them, in input order, and removes the file."""

    def __init__(self, pool, scenarios: list[Scenario], net, inputs: list[np.ndarray],
                 hydraulics: SharedHydraulics | None = None):
        from concurrent.futures import Future

        from dwqc_cli.plant.quality_run import scratch_dir, shares_hydraulics

        def submit(fn, job):
            if pool is not None:
                return pool.submit(fn, job)
            f = Future()
            f.set_result(fn(job))
            return f
        jobs = list(zip(scenarios, [net] * len(inputs), inputs))
        self._dir = None
        shared = pool is not None and shares_hydraulics(scenarios)
        if hydraulics is not None and not (shared and shares_hydraulics(
                [hydraulics.scenario] + list(scenarios))):
            hydraulics.cancel()
            hydraulics = None
        # on a pool only: EPANET keeps a run's hydraulics in a scratch file it names in the
        # working directory, which the pool's workers have private (:func:`experiment_pool`)
        if hydraulics is not None:
            self._dir = hydraulics.dir
            try:
                nw = hydraulics.future.result().warnings
            except BaseException:
                self._remove()
                raise
            self._futs = [submit(_run_quality, j + (hydraulics.path, nw)) for j in jobs]
        elif shared and len(jobs) > 1:
            self._dir = scratch_dir()
            hyd = self._dir / "run.hyd"
            try:
                first = submit(_run_one, jobs[0] + (hyd,))
                nw = first.result().warnings
            except BaseException:
                self._remove()
                raise
            self._futs = [first] + [submit(_run_quality, j + (hyd, nw)) for j in jobs[1:]]
        else:
            self._futs = [submit(_run_one, j) for j in jobs]

    def results(self) -> list[ExperimentResult]:
        try:
            return [f.result() for f in self._futs]
        finally:
            self._remove()

    def _remove(self) -> None:
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def _init_worker(parent_pid: int, cwd: str) -> None:
    die_with_parent(parent_pid)
    os.chdir(cwd)


@contextmanager
def experiment_pool(workers: int):
    """A process pool (fork where available) for :class:`ExperimentBatch`: its workers end
    with this process and work in a private directory (EPANET's scratch files land there, and
    go with it, also when a run is killed), removed when the pool closes."""
    from dwqc_cli.plant.quality_run import scratch_dir
    cwd = scratch_dir()
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(os.getpid(), str(cwd))) as ex:
            yield ex
    finally:
        shutil.rmtree(cwd, ignore_errors=True)


def run_experiments(scenarios: list[Scenario], net, inputs: list[np.ndarray],
                    workers: int | None = None) -> list[ExperimentResult]:
    """Run experiment i with ``scenarios[i]`` and ``inputs[i]``, in parallel over ``workers``
    processes (fork), results in input order."""
    workers = default_workers() if workers is None else workers
    if workers <= 1 or len(inputs) <= 1:
        return ExperimentBatch(None, scenarios, net, inputs).results()
    with experiment_pool(workers) as ex:
        return ExperimentBatch(ex, scenarios, net, inputs).results()
