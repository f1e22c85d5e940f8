"""Identification of one operational state, and of every state of a scenario.

    identify_state(scenario, network, state, settings)  -> StateResult (model + diagnostics)
    prepare_state(...) / fit_state(...)                  the same in two halves (structure and
                                                         design | estimation and validation)

Steps per state:

1. structure from the partition path kernel (fallback: own tracking), pruned; at *transition
   steps* (a booster's share of a row jumps between samples) the neighbouring steps' delay
   pairs are added (:func:`_time_union`);
2. excitation: E *output experiments* in the regime the MPC keeps (every SETPOINT booster active
   on its ladder level, random binary) + E_in *inflow experiments* with balanced pass-through
   blocks (upstream held) that observe the boosters' inflows + 1 validation experiment (fresh
   seed, the output design) -- all run in parallel through the plant adapter;
3. estimation (:mod:`.estimate`): output rows from the output experiments, inflow rows from the
   pass-through samples; steps whose leave-one-out residual stands out get richer structure and
   are refitted (:func:`_augment`);
4. output-error bound (thesis 3.7.2, bounded output error): 2-fold cross-fitting over the output
   experiments, each fold's model run with the max terms on the held-out inputs; the excess of
   the held-out outputs over the fold model's interval, enveloped over experiments and a time
   window and floored by its pooled 99.5% quantile per node, is added to free_lo/free_hi (and
   kept as ``StateModel.output_error``);
5. validation with the model's max terms (outlet = max(u, predicted inflow)) on the fresh run;
   node-to-node coefficients for ``settings.node_pairs`` (thesis 3.4.1.2).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dwqc_cli import __version__
from dwqc_cli.config.models import PLANT_FAULTS, Scenario
from dwqc_cli.identify.estimate import estimate
from dwqc_cli.identify.experiments import (Design, default_workers, ladder_levels, make_inputs,
                                           run_experiments, upstream_closure)
from dwqc_cli.identify.model import StateModel, Terms
from dwqc_cli.identify.structure import Structure, tracking_structure
from dwqc_cli.plant import Network, epanet_version, simulate_hydraulics


@dataclass(frozen=True)
class Settings:
    """Identification settings (all part of the artifact cache key).

    ``n_experiments`` estimation experiments per state; ``seed`` drives every random draw
    (validation uses the same design with seed stream 'validation'); ``horizon_s`` is added to
    the scenario duration (the MPC's prediction horizon) so models cover the run plus Hp;
    ``structure``: 'kernel' (partition path kernel) or 'tracking' (own fallback);
    ``prune``: prior coefficients below it are not estimated (they fall into the free response);
    ``uncertainty``: run each experiment under its own draw of the scenario's uncertainty.
    ``pass_prob``: pass-through blocks in the *output* experiments (default 0: every SETPOINT
    booster active on its ladder level, the regime the MPC keeps); the inflow model comes from
    ``n_inflow_experiments`` extra experiments with pass-through blocks (``inflow_pass_prob``).
    ``widen_select``: per monitored node, the output structure widened by +-this many samples
    (:func:`_widen`) replaces the kernel's own when it cuts the node's leave-one-out rms residual
    below ``widen_select_gain`` x the unwidened one (:func:`_select_widen`; 0: off).
    ``box``: parameter box, 'scaled' (closed form) or 'lp' (HiGHS). The output-error bound is
    cross-fitted over ``calibration_folds`` folds of the output experiments, enveloped over
    +-``error_window_steps`` steps, floored per node by the pooled ``error_quantile`` of the
    held-out excess, and scaled by ``error_factor``."""

    n_experiments: int = 32
    seed: int = 0
    horizon_s: float | None = None
    structure: str = "kernel"
    prune: float = 5e-3
    widen: int = 0
    widen_select: int = 1
    widen_select_gain: float = 0.7
    time_union: int = 1
    time_union_jump: float = 0.1
    augment_reach: int = 2
    augment_factor: float = 3.0
    augment_floor_mg_L: float = 2e-3
    amplitude_mg_L: float = 0.15
    margin_mg_L: float = 0.03
    pass_prob: float = 0.0
    n_inflow_experiments: int = 6
    inflow_pass_prob: float = 0.5
    box: str = "scaled"
    calibration_folds: int = 2
    error_window_steps: int = 6
    error_factor: float = 1.0
    error_quantile: float = 0.995
    pass_block_steps: int = 24
    hold_steps: int = 1
    ridge: float = 1e-3
    inflow_ridge: float = 1e-3
    free_ridge: float = 1e-9
    ridge_per_param: float = 0.0
    residual_margin_mg_L: float = 1e-3
    uncertainty: bool = False
    hold_upstream: bool = True
    node_pairs: tuple[tuple[str, str], ...] = (("9", "12"),)
    workers: int | None = None

    def key(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "workers"}
        return d


@dataclass
class StateResult:
    model: StateModel
    fit: dict
    timings: dict
    validation: dict = field(default_factory=dict)    # arrays for plots
    design: Design | None = None


def horizon_of(scenario: Scenario, settings: Settings) -> float:
    if settings.horizon_s is not None:
        return float(settings.horizon_s)
    c = scenario.controller
    return float(getattr(c, "prediction_horizon", 86400.0))


def state_faults(scenario: Scenario) -> list[tuple[str, list]]:
    """(name, plant faults held on) of every operational state: the partition stage's list when
    available, else 'normal' plus each plant fault alone."""
    plant = [f for f in scenario.faults if f.type in PLANT_FAULTS]
    out = [("normal", [])]
    try:
        from dwqc_cli.hydraulics.states import fault_groups
        groups = fault_groups(plant)
    except ImportError:  # pragma: no cover - partition stage absent
        groups = [(f,) for f in plant]
    for g in groups:
        out.append(("+".join(sorted(f.id for f in g)) if len(g) > 1 else g[0].id, list(g)))
    return out


def _structure(kind: str, scenario: Scenario, net: Network, faults: list, duration: float,
               dt: float, K: int, name: str, widen: int | None = None) -> tuple[Structure, float]:
    t0 = time.perf_counter()
    bidx = [net.node_index(b) for b in scenario.booster_ids]
    if kind == "kernel":
        try:
            from dwqc_cli.hydraulics import state_hydraulics
            from dwqc_cli.partition import path_kernel
        except ImportError:
            kind = "tracking"
    if kind == "kernel":
        st = state_hydraulics(net, faults, duration_s=duration, control_step_s=dt,
                              scenario=scenario, name=name)
        pk = path_kernel(net, st, scenario.boosters, scenario.monitored_ids, dt, K)
        parts = []
        for kd, t in ((0, pk.terms), (1, pk.inflow)):
            k = t.out_step
            ok = (k < K) & (k >= 1)
            parts.append((k[ok], t.row[ok], t.b[ok], t.d[ok], t.coef[ok],
                          np.full(ok.sum(), kd)))
        k, row, b, d, c, kd = (np.concatenate(x) for x in zip(*parts))
        key = np.stack([kd, row, k, b, d], axis=1)
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        prior = np.zeros(len(uniq))
        np.add.at(prior, inv.ravel(), c)
        s = Structure(k=uniq[:, 2], row=uniq[:, 1], b=uniq[:, 3], d=uniq[:, 4], prior=prior,
                      kind=uniq[:, 0], source="partition.path_kernel")
        widen = 1 if widen is None else widen
    else:
        held = [f.model_copy(update={"start": 0.0, "end": None}) for f in faults]
        hyd = simulate_hydraulics(net.path, held, duration_s=duration, control_step_s=dt,
                                  scenario=scenario, network=net, hold=False)
        s = tracking_structure(net, hyd, booster_nodes=bidx,
                               setpoint=np.array([b.type == "SETPOINT" for b in scenario.boosters]),
                               monitored_nodes=[net.node_index(m) for m in scenario.monitored_ids],
                               control_step_s=dt, n_steps=K)
        widen = 0 if widen is None else widen
    return _widen(s, widen, K), time.perf_counter() - t0


def _widen(s: Structure, widen: int, K: int) -> Structure:
    """Add, for every term, the same injection step arriving ``widen`` samples earlier/later
    (prior 0): EPANET's arrival may fall a sample either side of the tracked one."""
    if widen <= 0 or len(s.k) == 0:
        return s
    sh = np.arange(-widen, widen + 1)
    n0 = s.k.size
    k = np.tile(s.k, sh.size) + np.repeat(sh, n0)
    d = np.tile(s.d, sh.size) + np.repeat(sh, n0)
    row, b, kd = (np.tile(x, sh.size) for x in (s.row, s.b, s.kind))
    c = np.concatenate([s.prior * (1.0 if x == 0 else 0.0) for x in sh])
    ok = (k >= 1) & (k < K) & (d >= 1)
    key = np.stack([kd[ok], row[ok], k[ok], b[ok], d[ok]], axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    prior = np.zeros(len(uniq))
    np.add.at(prior, inv.ravel(), c[ok])
    return Structure(k=uniq[:, 2], row=uniq[:, 1], b=uniq[:, 3], d=uniq[:, 4], prior=prior,
                     kind=uniq[:, 0], source=s.source)


def _time_union(s: Structure, reach: int, K: int, kinds: tuple[int, ...] = (0,),
                gain_jump: float = 0.1) -> Structure:
    """At *transition steps* add to an output step k of a row the (booster, delay) pairs its
    neighbouring steps k +- 1..reach carry (prior 0). A transition step is one where some
    booster's summed prior on the row changes by >= ``gain_jump`` from k-1 or to k+1 (a pump or
    tank switch re-routes the water inside the step): EPANET's sample can fall on either side of
    the switch, and without the neighbours' terms the free term absorbs a booster's share.
    Also a step where a booster's mean delay on the row drifts by >= 1 step on both sides
    (same direction): the sample mixes departures the neighbouring steps carry.
    Elsewhere the structure is left alone (more terms would only cost variance)."""
    if reach <= 0 or len(s.k) == 0:
        return s
    m = np.isin(s.kind, kinds)
    R = int(s.row.max()) + 1
    nb = int(s.b.max()) + 1
    nk = 2
    gain = np.zeros((nk, R, K + 1, nb))
    np.add.at(gain, (s.kind[m], s.row[m], s.k[m], s.b[m]), s.prior[m])
    dg = np.abs(np.diff(gain, axis=2)).max(axis=3)          # (nk, R, K): change k -> k+1
    flag = np.zeros((nk, R, K + 1), bool)
    flag[:, :, :-1] |= dg >= gain_jump
    flag[:, :, 1:] |= dg >= gain_jump
    # sustained delay drift: a booster's (gain-weighted) mean delay on the row moves by >= 1
    # step from k-1 to k and again from k to k+1 in the same direction (the flow accelerates
    # or slows inside the steps): the sample mixes departures the kernel puts at k-1 or k+1
    dsum = np.zeros((nk, R, K + 1, nb))
    np.add.at(dsum, (s.kind[m], s.row[m], s.k[m], s.b[m]), s.prior[m] * s.d[m])
    big = gain >= 0.2
    mdel = np.where(big, dsum / np.where(big, gain, 1.0), np.nan)
    dd = np.diff(mdel, axis=2)                                   # (nk, R, K, nb)
    with np.errstate(invalid="ignore"):
        drift = ((dd[:, :, :-1] <= -1) & (dd[:, :, 1:] <= -1)) | (
            (dd[:, :, :-1] >= 1) & (dd[:, :, 1:] >= 1))
    flag[:, :, 1:-1] |= drift.any(axis=3)
    parts = [(s.kind, s.row, s.k, s.b, s.d, s.prior)]
    for sh in [x for r in range(1, reach + 1) for x in (-r, r)]:
        k = s.k[m] + sh
        kc = np.clip(k, 0, K)
        ok = (k >= 1) & (k < K) & (k - s.d[m] >= 0) & flag[s.kind[m], s.row[m], kc]
        parts.append((s.kind[m][ok], s.row[m][ok], k[ok], s.b[m][ok], s.d[m][ok],
                      np.zeros(ok.sum())))
    kd, row, k, b, d, c = (np.concatenate(x) for x in zip(*parts))
    key = np.stack([kd, row, k, b, d], axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    prior = np.zeros(len(uniq))
    np.add.at(prior, inv.ravel(), c)
    return Structure(k=uniq[:, 2], row=uniq[:, 1], b=uniq[:, 3], d=uniq[:, 4], prior=prior,
                     kind=uniq[:, 0], source=s.source)


def _augment(s: Structure, loo_rms: np.ndarray, reach: int, K: int, factor: float,
             floor: float) -> tuple[Structure, int]:
    """Add, at (row, k) whose leave-one-out rms residual exceeds ``factor`` x the row's median
    (and ``floor`` mg/L), every (booster, delay + {-1, 0, 1}) pair the row carries at steps
    k - reach .. k + reach (prior 0). Returns the structure and the number of flagged steps."""
    R = loo_rms.shape[1]
    med = np.median(loo_rms[1:], axis=0)
    flag = (loo_rms > np.maximum(factor * med, floor)[None, :])
    flag[0] = False
    fk, fr = np.nonzero(flag)
    if fk.size == 0:
        return s, 0
    parts = [(s.k, s.row, s.b, s.d, s.prior)]
    # candidate pairs: every term of the row at k' in [k - reach, k + reach], moved to k
    order = np.lexsort((s.k, s.row))
    sk, sr, sb, sd = s.k[order], s.row[order], s.b[order], s.d[order]
    key = sr * (K + 1) + sk
    for r, k in zip(fr, fk):
        a = np.searchsorted(key, r * (K + 1) + max(k - reach, 0))
        z = np.searchsorted(key, r * (K + 1) + min(k + reach, K - 1), side="right")
        if z <= a:
            continue
        bb = np.repeat(sb[a:z], 3)
        dd = (sd[a:z][:, None] + np.array([-1, 0, 1])[None, :]).ravel()
        ok = (dd >= 1) & (k - dd >= 0)
        n = int(ok.sum())
        parts.append((np.full(n, k), np.full(n, r), bb[ok], dd[ok], np.zeros(n)))
    k, row, b, d, c = (np.concatenate(x) for x in zip(*parts))
    kd = np.zeros_like(k)
    keyu = np.stack([kd, row, k, b, d], axis=1)
    uniq, inv = np.unique(keyu, axis=0, return_inverse=True)
    prior = np.zeros(len(uniq))
    np.add.at(prior, inv.ravel(), c)
    return Structure(k=uniq[:, 2], row=uniq[:, 1], b=uniq[:, 3], d=uniq[:, 4], prior=prior,
                     kind=uniq[:, 0], source=s.source), int(fk.size)


def _select_widen(outs: Structure, eo, N: int, X: np.ndarray, active: np.ndarray,
                  Y: np.ndarray, usable: np.ndarray, kw: dict, widen: int, gain: float, K: int):
    """Per output row, keep the kernel's delays or widen them by +-``widen`` samples, whichever
    the data explain better. The path kernel's transit times can be off by a sample from
    EPANET's (Net3: long low-velocity mains, pump/tank switches inside a step); with excitation
    that changes every step, a term one sample off is uncorrelated with what arrives, is
    estimated ~0, and its share of the gain lands in the free term -- right only at the
    experiments' mean input level, biased by (missing gain) x (u - mean) elsewhere (Net3 at a
    constant 0.3 mg/L: up to 0.07 mg/L). A row takes the widened structure when its mean
    leave-one-out rms residual drops below ``gain`` x the unwidened one (more parameters that
    only fit noise do not pass: the benchmark keeps its structure). Returns (structure,
    estimate, widened rows)."""
    wide = _widen(outs, widen, K)
    ew = estimate(wide.k, wide.row, wide.b, wide.d, wide.prior, N, X, active, Y, usable, **kw)
    r0 = np.sqrt(np.mean(eo.loo_rms[1:] ** 2, axis=0))
    r1 = np.sqrt(np.mean(ew.loo_rms[1:] ** 2, axis=0))
    rows = np.nonzero(r1 < gain * r0)[0]
    if rows.size == 0:
        return outs, eo, []
    keep0, keep1 = ~np.isin(outs.row, rows), np.isin(wide.row, rows)
    s = Structure(*(np.concatenate([getattr(outs, a)[keep0], getattr(wide, a)[keep1]])
                    for a in ("k", "row", "b", "d", "prior", "kind")), outs.source)
    est = estimate(s.k, s.row, s.b, s.d, s.prior, N, X, active, Y, usable, **kw)
    return s, est, [int(r) for r in rows]


def _source_max(scenario: Scenario, net: Network) -> float:
    vals = [float(net.initial_quality[i]) for i, t in enumerate(net.node_types)
            if t in ("reservoir", "tank")]
    vals += [v[1] for n, v in net.sources.items() if n not in scenario.booster_ids]
    if scenario.quality is not None:
        vals += [s.value for s in scenario.quality.sources]
    return max(vals) if vals else 0.0


def _prune(s: Structure, thr: float) -> Structure:
    # keep every term of a (kind, row, k, b) whose total prior reaches thr (the widened
    # neighbours carry prior 0 and stay with their kernel term)
    key = ((s.kind * 10_000_000 + s.row) * 100_000 + s.k) * 1000 + s.b
    _u, inv = np.unique(key, return_inverse=True)
    tot = np.bincount(inv.ravel(), weights=s.prior)
    near = np.zeros(len(s.k), bool)
    # a widened term survives when its own-injection kernel term does
    key2 = ((s.kind * 10_000_000 + s.row) * 100_000 + (s.k - s.d)) * 1000 + s.b
    strong = s.prior >= thr
    near = np.isin(key2, key2[strong])
    m = near & (s.d >= 1) & (tot[inv.ravel()] > 0)
    m = (s.prior >= thr) & (s.d >= 1)
    return Structure(s.k[m], s.row[m], s.b[m], s.d[m], s.prior[m], s.kind[m], s.source)


@dataclass
class Prepared:
    """Everything of one state before the EPANET experiments run (see :func:`prepare_state`).

    ``inputs``/``scenarios`` hold, in this order, the ``n_out`` output experiments (all SETPOINT
    boosters active: the regime the MPC keeps), the ``n_in`` inflow experiments (pass-through
    blocks, to observe booster inflows) and the validation experiment (fresh seed, output design)."""

    name: str
    faults: list
    K: int
    dt: float
    structure: Structure
    design: Design
    inflow_design: Design | None
    n_out: int
    n_in: int
    inputs: list
    scenarios: list
    timings: dict


def prepare_state(scenario: Scenario, net: Network, name: str, faults: list,
                  settings: Settings) -> Prepared:
    """Structure, excitation designs, input sequences and per-experiment scenarios of a state."""
    tt: dict[str, float] = {}
    dt = float(scenario.time.control_step)
    run = float(scenario.time.duration if scenario.time.duration is not None else net.duration_s)
    K = int(round((run + horizon_of(scenario, settings)) / dt))
    duration = K * dt
    B = len(scenario.boosters)
    structure, tt["structure_s"] = _structure(settings.structure, scenario, net, faults,
                                              duration, dt, K, name, 0)
    structure = _widen(_prune(structure, settings.prune), settings.widen, K)
    structure = _time_union(structure, settings.time_union, K, gain_jump=settings.time_union_jump)
    infl = structure.select(1)
    lo, hi, passes = ladder_levels(scenario, (infl.k, infl.row, infl.b, infl.d, infl.prior), K,
                                   _source_max(scenario, net), amplitude=settings.amplitude_mg_L,
                                   margin=settings.margin_mg_L)
    upstream, lead = upstream_closure((infl.k, infl.row, infl.b, infl.d, infl.prior), B, K)
    held_up = upstream if settings.hold_upstream else None
    design = Design(lo=lo, hi=hi, passes=passes if settings.pass_prob > 0 else passes & False,
                    hold_steps=settings.hold_steps, pass_prob=settings.pass_prob,
                    pass_block_steps=settings.pass_block_steps, upstream=held_up, lead=lead)
    n_in = settings.n_inflow_experiments if passes.any() else 0
    inflow_design = Design(lo=lo, hi=hi, passes=passes, hold_steps=settings.hold_steps,
                           pass_prob=settings.inflow_pass_prob,
                           pass_block_steps=settings.pass_block_steps, upstream=held_up,
                           lead=lead, pass_pattern="alternate") if n_in else None
    E = settings.n_experiments
    inputs = [make_inputs(design, K, settings.seed, e) for e in range(E)]
    inputs += [make_inputs(inflow_design, K, settings.seed, 2_000_000 + i) for i in range(n_in)]
    inputs.append(make_inputs(design, K, settings.seed, 1_000_003))   # validation: fresh seed
    held = [f.model_copy(update={"start": 0.0, "end": None}) for f in faults]
    base = scenario.model_copy(update={
        "time": scenario.time.model_copy(update={"duration": duration}), "faults": held})
    scs = []
    for e in range(len(inputs)):
        unc = base.uncertainty
        if settings.uncertainty and unc.active:
            unc = unc.model_copy(update={"seed": int(unc.seed) + 1000 + e})
        elif not settings.uncertainty:
            unc = unc.model_copy(update={"demand": 0.0, "bulk": 0.0, "wall": 0.0})
        scs.append(base.model_copy(update={"uncertainty": unc}))
    return Prepared(name=name, faults=faults, K=K, dt=dt, structure=structure, design=design,
                    inflow_design=inflow_design, n_out=E, n_in=n_in, inputs=inputs,
                    scenarios=scs, timings=tt)


def identify_state(scenario: Scenario, net: Network, name: str, faults: list,
                   settings: Settings) -> StateResult:
    """Identify the model of one operational state (faults held on from t = 0)."""
    t_start = time.perf_counter()
    prep = prepare_state(scenario, net, name, faults, settings)
    t0 = time.perf_counter()
    results = run_experiments(prep.scenarios, net, prep.inputs, workers=settings.workers)
    prep.timings["experiments_s"] = time.perf_counter() - t0
    return fit_state(scenario, net, prep, results, settings, t_start)


def _with_terms(model: StateModel, terms: Terms, free, free_lo, free_hi, **kw) -> StateModel:
    return StateModel(state=model.state, boosters=model.boosters,
                      booster_types=model.booster_types, nodes=model.nodes,
                      control_step_s=model.control_step_s, n_steps=model.n_steps, terms=terms,
                      free=free, free_lo=free_lo, free_hi=free_hi,
                      inflow_terms=kw.get("inflow_terms", model.inflow_terms),
                      inflow_free=kw.get("inflow_free", model.inflow_free),
                      output_error=kw.get("output_error", model.output_error),
                      metadata=kw.get("metadata", model.metadata))


def _window_max(a: np.ndarray, w: int) -> np.ndarray:
    """Running max over |k' - k| <= w along axis 0."""
    if w <= 0:
        return a.copy()
    out = a.copy()
    for s in range(1, w + 1):
        out[s:] = np.maximum(out[s:], a[:-s])
        out[:-s] = np.maximum(out[:-s], a[s:])
    return out


def fit_state(scenario: Scenario, net: Network, prep: Prepared, results: list,
              settings: Settings, t_start: float | None = None) -> StateResult:
    """Estimation, output-error calibration, model and validation of a prepared state from its
    experiment results (in :class:`Prepared` order)."""
    t_start = time.perf_counter() if t_start is None else t_start
    tt = dict(prep.timings)
    name, faults, K, dt = prep.name, prep.faults, prep.K, prep.dt
    structure, design = prep.structure, prep.design
    outs, infl = structure.select(0), structure.select(1)
    B, N = len(scenario.boosters), len(scenario.monitored)
    E, E_in = prep.n_out, prep.n_in
    t0 = time.perf_counter()
    bidx = np.array([net.node_index(b) for b in scenario.booster_ids])
    midx = np.array([net.node_index(m) for m in scenario.monitored_ids])
    sp_mask = np.array([b.type == "SETPOINT" for b in scenario.boosters])
    est_res = results[:E + E_in]
    U = np.stack([r.u for r in est_res])                           # (E + E_in, K, B)
    Q = np.stack([r.quality for r in est_res])                     # (E + E_in, K+1, n)
    V = Q[:, 1:, :][:, :, bidx]                                    # outlet over step j
    X = np.where(sp_mask, V, U)
    # with upstream held during pass-through the sampled outlet is the outlet over the step
    active = np.ones_like(V, dtype=bool) if settings.hold_upstream else np.where(
        sp_mask, (np.abs(V - U) < 1e-6) & (U > 0), True)
    Y = Q[:E, :K, :][:, :, midx]
    usable = np.ones_like(Y, dtype=bool)
    kw = dict(ridge=settings.ridge, margin=settings.residual_margin_mg_L, box=settings.box,
              free_ridge=settings.free_ridge, ridge_per_param=settings.ridge_per_param)
    eo = estimate(outs.k, outs.row, outs.b, outs.d, outs.prior, N, X[:E], active[:E], Y, usable,
                  **kw)
    widened_rows: list[int] = []
    if settings.widen_select > 0:
        outs, eo, widened_rows = _select_widen(outs, eo, N, X[:E], active[:E], Y, usable, kw,
                                               settings.widen_select,
                                               settings.widen_select_gain, K)
    n_flag = 0
    if settings.augment_reach > 0:
        # residual-driven structure augmentation: where the leave-one-out residual of a
        # (node, step) stands out, the path analysis missed a path (a switch inside the step);
        # give that step the neighbouring steps' (booster, delay +- 1) pairs and refit
        outs, n_flag = _augment(outs, eo.loo_rms, settings.augment_reach, K,
                                settings.augment_factor, settings.augment_floor_mg_L)
        if n_flag:
            eo = estimate(outs.k, outs.row, outs.b, outs.d, outs.prior, N, X[:E], active[:E],
                          Y, usable, **kw)
    # inflow rows (all experiments): observed at sample k when the booster passed its inflow
    # on over step k-1
    Yin = Q[:, :K, :][:, :, bidx]
    usable_in = np.zeros_like(Yin, dtype=bool)
    usable_in[:, 1:, :] = (V[:, :-1, :] > U[:, :-1, :] + 1e-6) | (U[:, :-1, :] == 0)
    usable_in &= sp_mask
    ei = estimate(infl.k, infl.row, infl.b, infl.d, infl.prior, B, X, active, Yin, usable_in,
                  ridge=settings.inflow_ridge, margin=settings.residual_margin_mg_L,
                  box=settings.box, free_ridge=settings.inflow_ridge,
                  free_prior=_source_max(scenario, net) * 0.5)
    # steps with no inflow observation keep the structure's prior and the sources' free level
    src = _source_max(scenario, net)
    # (no pass-through observed at that step: the sources fill what the boosters' terms leave)
    csum = np.zeros((K, B))
    np.add.at(csum, (infl.k, infl.row), ei.nominal)
    inflow_free = np.where(ei.n_used == 0, np.clip(1.0 - csum, 0.0, 1.0) * src, ei.free) * sp_mask
    meta = {"dwqc_version": __version__, "epanet_version": epanet_version(),
            "inp_sha256": net.sha256, "settings": settings.key(), "faults": [f.id for f in faults],
            "structure_source": structure.source, "design": design.to_dict(),
            "inflow_design": prep.inflow_design.to_dict() if prep.inflow_design else None,
            "inflow_lo_hi_note": "inflow terms carry set-membership boxes (lo/hi)",
            "output_error_note": "free_lo/free_hi include the calibrated output-error bound "
                                 "output_error (mg/L, cross-fitted on the estimation "
                                 "experiments, not the validation run)"}
    box_model = StateModel(
        state=name, boosters=tuple(scenario.booster_ids),
        booster_types=tuple(b.type for b in scenario.boosters),
        nodes=tuple(scenario.monitored_ids), control_step_s=dt, n_steps=K,
        terms=Terms(outs.k, outs.row, outs.b, outs.d, eo.nominal, eo.lo, eo.hi).sorted_by_k(),
        free=eo.free, free_lo=eo.free_lo, free_hi=eo.free_hi,
        inflow_terms=Terms(infl.k, infl.row, infl.b, infl.d, ei.nominal, ei.lo,
                           ei.hi).sorted_by_k(),
        inflow_free=inflow_free, metadata=meta)
    tt["estimation_s"] = time.perf_counter() - t0
    # -- output-error bound (thesis 3.7.2: bounded output error), from data not validated on:
    # 2-fold cross-fitting over the output experiments. Each fold's model (nominal and box,
    # fitted on the other fold) is run with the max terms on the held-out inputs; how far the
    # held-out output falls outside the fold model's interval is the output error. The bound
    # at (k, node) is the envelope over the held-out experiments and |k' - k| <= w.
    t0 = time.perf_counter()
    folds = max(2, min(settings.calibration_folds, E))
    Y_out = Q[:E, :K, :][:, :, midx]
    resid = np.zeros((E, K, N))
    exc = np.zeros((E, K, N))
    for f in range(folds):
        te = np.arange(E) % folds == f
        tr = ~te
        ef = estimate(outs.k, outs.row, outs.b, outs.d, outs.prior, N, X[:E][tr],
                      active[:E][tr], Y_out[tr], usable[tr], **kw)
        mf = _with_terms(box_model, Terms(outs.k, outs.row, outs.b, outs.d, ef.nominal,
                                          ef.lo, ef.hi).sorted_by_k(),
                         ef.free, ef.free_lo, ef.free_hi)
        sf = simulate_with_max(mf, U[:E][te])
        resid[te] = Y_out[te] - sf["y"]
        exc[te] = np.maximum(Y_out[te] - sf["y_hi"], sf["y_lo"] - Y_out[te])
    full = simulate_with_max(box_model, U[:E], bounds=False)
    exc = np.maximum(exc, 0.0)
    exc[:, 0] = 0.0
    # local envelope (time-varying), floored per node by the pooled ``error_quantile`` of the
    # excess over all held-out experiments and steps: a new run exchangeable with the
    # estimation runs then falls inside at least that often per node (split-conformal argument)
    floor = np.quantile(exc[:, 1:].reshape(-1, N), settings.error_quantile, axis=0)
    sigma = np.maximum(_window_max(exc.max(axis=0), settings.error_window_steps), floor)
    sigma = sigma * settings.error_factor
    meta["calibration"] = {"folds": folds, "window_steps": settings.error_window_steps,
                           "quantile": settings.error_quantile,
                           "floor_mg_L": {n: float(x) for n, x in zip(scenario.monitored_ids, floor)},
                           "factor": settings.error_factor,
                           "cv_rmse_mg_L": float(np.sqrt(np.mean(resid[:, 1:] ** 2)))}
    model = _with_terms(box_model, box_model.terms, eo.free, eo.free_lo - sigma,
                        eo.free_hi + sigma, output_error=sigma, metadata=meta)
    tt["calibration_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    val = results[E + E_in]
    vq = val.quality
    y_true = vq[:K][:, midx]
    sim = simulate_with_max(model, val.u)
    ls_model = _with_terms(model, Terms(outs.k, outs.row, outs.b, outs.d, eo.ls, eo.ls,
                                        eo.ls).sorted_by_k(), eo.free_ls, eo.free_ls, eo.free_ls)
    sim_ls = simulate_with_max(ls_model, val.u, bounds=False)
    fit = validation_metrics(model, y_true, sim, sim_ls, k_from=1)
    for n, node in enumerate(model.nodes):
        fit["nodes"][node]["output_error_bound_mean_mg_L"] = float(sigma[1:, n].mean())
        fit["nodes"][node]["cv_rmse_mg_L"] = float(np.sqrt(np.mean(resid[:, 1:, n] ** 2)))
    v_true = vq[1:K + 1][:, bidx]
    fit["boosters_inactive_fraction_validation"] = float(
        np.mean((v_true > val.u + 1e-6)[:, sp_mask] & (val.u[:, sp_mask] > 0)))
    fit["inflow_fit"] = _inflow_fit(model, X, Yin, usable_in)
    # the inflow model in the MPC regime: outlets the max terms predict on the output
    # experiments (held out from the inflow fit where no booster passed) vs the measured ones
    dv = np.abs(full["v"] - V[:E])
    for bi, bid in enumerate(model.boosters):
        if sp_mask[bi] and bid in fit["inflow_fit"]:
            fit["inflow_fit"][bid]["outlet_error_output_experiments_max_mg_L"] = float(dv[:, :, bi].max())
            fit["inflow_fit"][bid]["outlet_error_output_experiments_mean_mg_L"] = float(dv[:, :, bi].mean())
    fit["n_experiments"] = E
    fit["n_inflow_experiments"] = E_in
    fit["augmented_steps"] = int(n_flag)
    fit["widened_nodes"] = [model.nodes[r] for r in widened_rows]
    fit["n_terms"] = int(len(model.terms))
    fit["n_inflow_terms"] = int(len(model.inflow_terms))
    fit["mean_usable_experiments"] = float(eo.n_used[1:].mean())
    fit["design"] = design.to_dict()
    fit["calibration"] = meta["calibration"]
    fit["structure_source"] = structure.source
    fit["impact_coefficients"] = impact_summary(model)
    fit["node_to_node"] = node_to_node_fit(scenario, net, faults, K, dt, Q[:E], settings)
    fit["plant_warnings"] = int(sum(r.warnings for r in results))
    tt["validation_s"] = time.perf_counter() - t0
    tt["total_s"] = time.perf_counter() - t_start
    return StateResult(model=model, fit=fit, timings=tt, design=design,
                       validation={"u": val.u, "y_true": y_true, "v_true": v_true, **sim})


def _inflow_fit(model: StateModel, X: np.ndarray, Yin: np.ndarray, usable: np.ndarray) -> dict:
    """In-sample one-step fit of the inflow rows on the observed pass-through samples (measured
    regressors), per SETPOINT booster with observations."""
    it = model.inflow_terms
    K = min(model.n_steps, X.shape[1])
    pred = np.broadcast_to(model.inflow_free[:K], (X.shape[0], K, model.n_inputs)).copy()
    ok = (it.k < K) & (it.k - it.d >= 0)
    k, r, b, d, v = it.k[ok], it.row[ok], it.b[ok], it.d[ok], it.nominal[ok]
    for e in range(X.shape[0]):
        np.add.at(pred[e], (k, r), v * X[e, k - d, b])
    out = {}
    for bi, bid in enumerate(model.boosters):
        m = usable[:, :K, bi]
        if m.sum() == 0:
            continue
        err = (pred[:, :, bi] - Yin[:, :K, bi])[m]
        out[bid] = {"n_obs": int(m.sum()), "rmse_mg_L": float(np.sqrt(np.mean(err ** 2))),
                    "max_abs_mg_L": float(np.max(np.abs(err)))}
    return out


def simulate_with_max(model: StateModel, u: np.ndarray, bounds: bool = True) -> dict:
    """Simulate outputs for inputs ``u`` ((K, B), or (E, K, B) for a batch of experiments), with
    each SETPOINT booster's outlet v(j) = max(u(j), predicted inflow at t_{j+1}) (the model's max
    terms), sequentially.

    Returns y (K, N) nominal, y_lo/y_hi the interval the parameter boxes predict (for each term
    the smaller/larger of lo*v and hi*v, plus free_lo/free_hi: valid for inputs of either sign),
    v (K, B) and inflow (K+1, B) predicted, all in mg/L; row k is sample t_k (row 0 the free
    response). With a batch every array gets a leading experiment axis."""
    single = u.ndim == 2
    U = u[None] if single else u
    Eb = U.shape[0]
    K = min(model.n_steps, U.shape[1])
    B, N = model.n_inputs, model.n_outputs
    sp_mask = np.array([t == "SETPOINT" for t in model.booster_types])
    it = model.inflow_terms
    inflow_free = model.inflow_free if model.inflow_free is not None else np.zeros((model.n_steps, B))
    v = np.array(U[:, :K], dtype=float)
    inflow = np.zeros((Eb, K + 1, B))
    inflow[:, 0] = inflow_free[0]
    if len(it) and sp_mask.any():
        o = np.argsort(it.k, kind="stable")
        ks, rows, bs, ds, th = it.k[o], it.row[o], it.b[o], it.d[o], it.nominal[o]
        bnd = np.searchsorted(ks, np.arange(K + 2))
        # one-hot scatter matrix per step: inflow[kk] = free + contrib @ S
        for j in range(K):
            kk = j + 1
            if kk < model.n_steps:
                s0, s1 = bnd[kk], bnd[kk + 1]
                jj = kk - ds[s0:s1]
                x = np.where(jj >= 0, v[:, np.maximum(jj, 0), bs[s0:s1]], 0.0)  # (Eb, M)
                val = np.repeat(inflow_free[kk][None], Eb, axis=0)
                if s1 > s0:
                    S = np.zeros((s1 - s0, B))
                    S[np.arange(s1 - s0), rows[s0:s1]] = th[s0:s1]
                    val += x @ S
                inflow[:, kk] = val
            else:
                inflow[:, kk] = inflow[:, kk - 1]
            v[:, j] = np.where(sp_mask, np.maximum(U[:, j], inflow[:, kk]), U[:, j])
    out = {"y": _simulate_batch(model, v, "nominal")[:, :K]}
    if bounds:
        lo, hi = _interval_batch(model, v)
        out["y_lo"], out["y_hi"] = lo[:, :K], hi[:, :K]
    out["v"] = v
    out["inflow"] = inflow
    return {k: a[0] for k, a in out.items()} if single else out


def _simulate_batch(model: StateModel, v: np.ndarray, which: str) -> np.ndarray:
    """model.simulate for a batch v (E, K, B) -> (E, K + 1, N)."""
    Eb, K, B = v.shape
    H = min(K, model.n_steps - 1)
    G, f = model.prediction(0, H, np.zeros((0, B)), which)
    y = (G @ v[:, :H].reshape(Eb, -1).T).T + f
    free0 = {"nominal": model.free, "lo": model.free_lo, "hi": model.free_hi}[which][0]
    return np.concatenate([np.broadcast_to(free0, (Eb, 1, model.n_outputs)),
                           y.reshape(Eb, H, model.n_outputs)], axis=1)


def _interval_batch(model: StateModel, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval outputs for a batch of inputs of either sign (see StateModel.prediction_interval)."""
    vp, vn = np.maximum(v, 0.0), np.minimum(v, 0.0)
    lo_p, hi_p = _simulate_batch(model, vp, "lo"), _simulate_batch(model, vp, "hi")
    # negative parts: terms only (the free response is already in the positive part)
    Eb, K, B = v.shape
    H = min(K, model.n_steps - 1)
    if np.any(vn):
        Gl, _ = model.prediction(0, H, np.zeros((0, B)), "lo")
        Gh, _ = model.prediction(0, H, np.zeros((0, B)), "hi")
        x = vn[:, :H].reshape(Eb, -1).T
        lo_n = (Gh @ x).T.reshape(Eb, H, -1)
        hi_n = (Gl @ x).T.reshape(Eb, H, -1)
        lo_p[:, 1:] += lo_n
        hi_p[:, 1:] += hi_n
    # lo <= hi term by term is guaranteed by the estimation; keep the order safe anyway
    return np.minimum(lo_p, hi_p), np.maximum(lo_p, hi_p)


def validation_metrics(model: StateModel, y_true: np.ndarray, sim: dict, sim_ls: dict,
                       k_from: int = 1) -> dict:
    """RMSE / max |error| / fraction inside the bounds interval, overall and per node."""
    sl = slice(k_from, y_true.shape[0])
    err = sim["y"][sl] - y_true[sl]
    err_ls = sim_ls["y"][sl] - y_true[sl]
    tol = 1e-9
    inside = (y_true[sl] >= sim["y_lo"][sl] - tol) & (y_true[sl] <= sim["y_hi"][sl] + tol)
    width = sim["y_hi"][sl] - sim["y_lo"][sl]
    per = {}
    for n, node in enumerate(model.nodes):
        per[node] = {"validation_rmse_mg_L": float(np.sqrt(np.mean(err[:, n] ** 2))),
                     "validation_max_abs_mg_L": float(np.max(np.abs(err[:, n]))),
                     "validation_inside_bounds_fraction": float(np.mean(inside[:, n])),
                     "ls_validation_rmse_mg_L": float(np.sqrt(np.mean(err_ls[:, n] ** 2))),
                     "mean_interval_width_mg_L": float(np.mean(width[:, n]))}
    return {"validation_rmse_mg_L": float(np.sqrt(np.mean(err ** 2))),
            "validation_max_abs_mg_L": float(np.max(np.abs(err))),
            "validation_inside_bounds_fraction": float(np.mean(inside)),
            "ls_validation_rmse_mg_L": float(np.sqrt(np.mean(err_ls ** 2))),
            "ls_validation_max_abs_mg_L": float(np.max(np.abs(err_ls))),
            "mean_interval_width_mg_L": float(np.mean(width)),
            "validation_steps": [int(k_from), int(y_true.shape[0] - 1)],
            "nodes": per}


def node_to_node_fit(scenario: Scenario, net: Network, faults: list, K: int, dt: float,
                     Q: np.ndarray, settings: Settings, hour: tuple[float, float] = (10.0, 11.0)
                     ) -> dict:
    """Node-to-node models (thesis 3.4.1.2) for ``settings.node_pairs`` (src, dst): the
    structure (delays, prior coefficients of every link feeding dst) from the partition stage's
    :func:`node_to_node` in this state's hydraulics, the coefficients estimated by the same
    point-parametric estimator from the output experiments' node qualities ``Q`` (E, K+1, n).
    Returns per pair the summed src -> dst coefficient over hour ``hour`` (prior / nominal / box)."""
    if not settings.node_pairs:
        return {}
    try:
        from dwqc_cli.hydraulics import state_hydraulics
        from dwqc_cli.partition import node_to_node
    except ImportError:  # pragma: no cover - partition stage absent
        return {}
    k0, k1 = int(round(hour[0] * 3600 / dt)), int(round(hour[1] * 3600 / dt))
    out = {}
    if k1 >= K:
        return out
    # hydraulics only as far as the reported hour needs (plus the longest transit)
    Kn = min(K, k1 + int(round(3 * 3600 / dt)))
    st = state_hydraulics(net, faults, duration_s=Kn * dt, control_step_s=dt, scenario=scenario)
    n2n = node_to_node(net, st, dt)
    K = Kn
    Q = Q[:, :K + 1]
    for src, dst in settings.node_pairs:
        if not (net.has_node(src) and net.has_node(dst)):
            continue
        j = net.node_index(dst)
        sel = (n2n.dst == j) & (n2n.m >= 1) & (n2n.m < K) & (n2n.d >= 1)
        srcs = np.unique(n2n.src[sel])
        if srcs.size == 0:
            continue
        col = np.searchsorted(srcs, n2n.src[sel])
        m, d, c = n2n.m[sel], n2n.d[sel], n2n.coef[sel]
        key = np.stack([m, col, d], axis=1)
        uq, inv = np.unique(key, axis=0, return_inverse=True)
        prior = np.zeros(len(uq))
        np.add.at(prior, inv.ravel(), c)
        m, col, d = uq[:, 0], uq[:, 1], uq[:, 2]
        Xn = Q[:, :K, :][:, :, srcs]                   # y_src(j) at sample j
        Yn = Q[:, :K, j][:, :, None]
        est = estimate(m, np.zeros_like(m), col, d, prior, 1, Xn, np.ones_like(Xn, bool), Yn,
                       np.ones_like(Yn, bool), ridge=settings.ridge, box=settings.box)
        s_i = int(np.searchsorted(srcs, net.node_index(src)))
        if s_i >= srcs.size or srcs[s_i] != net.node_index(src):
            out[f"{src}->{dst}"] = {"hour": list(hour), "linked": False}
            continue
        mine = col == s_i

        def summed(v):
            a = np.zeros(K)
            np.add.at(a, m[mine], v[mine])
            return a[k0:k1 + 1]

        nom, pri = summed(est.nominal), summed(prior)
        out[f"{src}->{dst}"] = {
            "hour": list(hour), "linked": True,
            "sources": [net.node_ids[i] for i in srcs],
            "prior_min": float(pri.min()), "prior_max": float(pri.max()),
            "nominal_min": float(nom.min()), "nominal_max": float(nom.max()),
            "nominal_mean": float(nom.mean()), "lo_min": float(summed(est.lo).min()),
            "hi_max": float(summed(est.hi).max())}
    return out


def pair_coefficients(model: StateModel, booster: str, node: str, which: str = "nominal"
                      ) -> np.ndarray:
    """(n_steps,) impact coefficient of ``booster`` on ``node`` summed over its delay set,
    per output step k (the quantity of thesis Figs 6.16-6.20)."""
    t = model.terms
    b, n = model.boosters.index(str(booster)), model.nodes.index(str(node))
    m = (t.b == b) & (t.row == n)
    out = np.zeros(model.n_steps)
    np.add.at(out, t.k[m], getattr(t, which)[m])
    return out


def impact_summary(model: StateModel, hour: tuple[float, float] = (10.0, 11.0)) -> dict:
    """Per (booster -> node) pair with terms: min/max of the nominal summed coefficient and of
    its box in ``hour`` (h)."""
    dt = model.control_step_s
    k0, k1 = int(round(hour[0] * 3600 / dt)), int(round(hour[1] * 3600 / dt))
    t = model.terms
    out = {}
    pairs = sorted(set(zip(t.b.tolist(), t.row.tolist())))
    for b, n in pairs:
        bid, nid = model.boosters[b], model.nodes[n]
        nom = pair_coefficients(model, bid, nid)[k0:k1 + 1]
        if not np.any(nom):
            continue
        lo = pair_coefficients(model, bid, nid, "lo")[k0:k1 + 1]
        hi = pair_coefficients(model, bid, nid, "hi")[k0:k1 + 1]
        out[f"{bid}->{nid}"] = {"hour": list(hour), "nominal_min": float(nom.min()),
                                "nominal_max": float(nom.max()), "lo_min": float(lo.min()),
                                "hi_max": float(hi.max())}
    return out
