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
   seed, the output design) + where a booster's operating level lies outside its ladder band,
   ``n_regime_experiments`` *regime experiments* around the operating levels and one constant
   run at them (:func:`.experiments.regime_design`) -- all run in parallel through the plant
   adapter;
3. estimation (:mod:`.estimate`): output rows from the output and inflow experiments
   (``Settings.output_from_inflow``), inflow rows from the pass-through samples; steps whose leave-one-out residual stands out get richer structure and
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

from dwqc_cli._version import __version__
from dwqc_cli.config.models import PLANT_FAULTS, Quality, Scenario
from dwqc_cli.identify.calibration import _with_terms, calibrate_output_error
from dwqc_cli.identify.diagnostics import (impact_summary, inflow_fit, missed_nodes,
                                           node_to_node_fit, pair_coefficients, regime_fit,
                                           validation_metrics)
from dwqc_cli.identify.estimate import estimate
from dwqc_cli.identify.experiments import (Design, default_workers, ladder_levels, make_inputs,
                                           regime_design, run_experiments, upstream_closure)
from dwqc_cli.identify.model import StateModel, Terms
from dwqc_cli.identify.settings import Settings
from dwqc_cli.identify.regime import effective_source_max, mean_gains, operating_levels
from dwqc_cli.identify.simulation import simulate_with_max
from dwqc_cli.identify.structure import Structure
from dwqc_cli.identify.structure_edit import (_augment, _prune, _refit_changed, _select_widen,
                                              _structure,
                                              _time_union, _widen)
from dwqc_cli.plant import Network, epanet_version, quality_tolerance

# re-exported: these names lived here before the module was split
__all__ = ["Settings", "StateResult", "Prepared", "horizon_of", "state_faults", "prepare_state",
           "experiment_base", "hydraulics_scenario",
           "identify_state", "fit_state", "simulate_with_max", "validation_metrics",
           "node_to_node_fit", "pair_coefficients", "impact_summary", "default_workers",
           "Structure", "_augment", "_prune", "_select_widen", "_structure", "_time_union",
           "_widen"]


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


@dataclass
class Prepared:
    """Everything of one state before the EPANET experiments run (see :func:`prepare_state`).

    ``inputs``/``scenarios`` hold, in this order, the ``n_out`` output experiments (all SETPOINT
    boosters active: the regime the MPC keeps), the ``n_in`` inflow experiments (pass-through
    blocks, to observe booster inflows), the ``n_reg`` regime experiments
    (:func:`.experiments.regime_design`), the validation experiment (fresh seed, output design),
    with regime experiments the constant run at the operating levels, and where the estimation
    experiments run at a finer quality tolerance than the plant's, ``twin``: the index of
    output experiment 0's input run at the plant's (its difference from experiment 0 is the
    plant's segment-merging error, :func:`.calibration.calibrate_output_error`)."""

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
    regime: Design | None = None
    n_reg: int = 0
    twin: int | None = None


def experiment_base(scenario: Scenario, net: Network, faults: list, settings: Settings
                    ) -> tuple[Scenario, int]:
    """The scenario every experiment of a state runs (before its own uncertainty draw) and its
    length in control steps.

    Parameters
    ----------
    scenario, net
        The scenario and its network.
    faults : list
        The state's plant faults; held on from t = 0 to the end.
    settings : Settings
        Identification settings (the horizon added to the run).

    Returns
    -------
    (Scenario, int)
        The scenario with the duration of the run plus the horizon and the faults held, and
        that duration in control steps K. Its hydraulics are every experiment's (no demand
        noise unless ``settings.uncertainty``): they can start before the structure is known.
    """
    dt = float(scenario.time.control_step)
    run = float(scenario.time.duration if scenario.time.duration is not None else net.duration_s)
    K = int(round((run + horizon_of(scenario, settings)) / dt))
    held = [f.model_copy(update={"start": 0.0, "end": None}) for f in faults]
    base = scenario.model_copy(update={
        "time": scenario.time.model_copy(update={"duration": K * dt}), "faults": held})
    return base, K


def _quiet(scenario: Scenario) -> Scenario:
    unc = scenario.uncertainty.model_copy(update={"demand": 0.0, "bulk": 0.0, "wall": 0.0})
    return scenario.model_copy(update={"uncertainty": unc})


def prepare_state(scenario: Scenario, net: Network, name: str, faults: list,
                  settings: Settings) -> Prepared:
    """Structure, excitation designs, input sequences and per-experiment scenarios of a state."""
    tt: dict[str, float] = {}
    dt = float(scenario.time.control_step)
    run = float(scenario.time.duration if scenario.time.duration is not None else net.duration_s)
    base, K = experiment_base(scenario, net, faults, settings)
    duration = K * dt
    B = len(scenario.boosters)
    structure, tt["structure_s"] = _structure(settings.structure, scenario, net, faults,
                                              duration, dt, K, name, 0)
    structure = _widen(_prune(structure, settings.prune), settings.widen, K)
    structure = _time_union(structure, settings.time_union, K, gain_jump=settings.time_union_jump)
    infl = structure.select(1)
    src = effective_source_max(scenario, net)
    center = None
    if settings.design_center:
        outs = structure.select(0)
        k_run = max(int(round(run / dt)), 2)
        gains = mean_gains(outs.k, outs.row, outs.b, outs.prior, len(scenario.monitored), B,
                           k_from=k_run // 4, k_to=k_run)
        center = operating_levels(scenario, gains, src)
    lo, hi, passes = ladder_levels(scenario, (infl.k, infl.row, infl.b, infl.d, infl.prior), K,
                                   src, amplitude=settings.amplitude_mg_L,
                                   margin=settings.margin_mg_L, center=center,
                                   cap=settings.design_cap)
    upstream, lead = upstream_closure((infl.k, infl.row, infl.b, infl.d, infl.prior), B, K)
    held_up = upstream if settings.hold_upstream else None
    design = Design(lo=lo, hi=hi, passes=passes if settings.pass_prob > 0 else passes & False,
                    hold_steps=settings.hold_steps, pass_prob=settings.pass_prob,
                    pass_block_steps=settings.pass_block_steps, upstream=held_up, lead=lead,
                    center=center)
    n_in = settings.n_inflow_experiments if passes.any() else 0
    inflow_design = Design(lo=lo, hi=hi, passes=passes, hold_steps=settings.hold_steps,
                           pass_prob=settings.inflow_pass_prob,
                           pass_block_steps=settings.pass_block_steps, upstream=held_up,
                           lead=lead, pass_pattern="alternate") if n_in else None
    E = settings.n_experiments
    inputs = [make_inputs(design, K, settings.seed, e) for e in range(E)]
    inputs += [make_inputs(inflow_design, K, settings.seed, 2_000_000 + i) for i in range(n_in)]
    reg = (regime_design(scenario, design, center, settings.amplitude_mg_L,
                         max(1, int(round(settings.regime_hold_s / dt))))
           if settings.n_regime_experiments > 0 else None)
    n_reg = settings.n_regime_experiments if reg is not None else 0
    inputs += [make_inputs(reg, K, settings.seed, 3_000_000 + i) for i in range(n_reg)]
    inputs.append(make_inputs(design, K, settings.seed, 1_000_003))   # validation: fresh seed
    if reg is not None:     # the constant run at the operating levels (fit.json regime_fit)
        inputs.append(np.repeat(np.clip(reg.center, reg.lo, reg.hi)[None, :], K, axis=0))
    scs = []
    for e in range(len(inputs)):
        unc = base.uncertainty
        if settings.uncertainty and unc.active:
            scs.append(base.model_copy(update={"uncertainty": unc.model_copy(
                update={"seed": int(unc.seed) + 1000 + e})}))
        elif not settings.uncertainty:
            scs.append(_quiet(base))
        else:
            scs.append(base)
    twin = None
    tol = settings.experiment_tolerance_mg_L
    if tol is not None and tol < quality_tolerance(base.quality, net):
        # the estimation experiments at the finer tolerance; the validation run, the
        # regime check and a twin of output experiment 0 at the plant's
        n_est = E + n_in + n_reg
        inputs.append(inputs[0])
        scs.append(scs[0])
        scs[:n_est] = [_with_tolerance(x, tol) for x in scs[:n_est]]
        twin = len(inputs) - 1
    return Prepared(name=name, faults=faults, K=K, dt=dt, structure=structure, design=design,
                    inflow_design=inflow_design, n_out=E, n_in=n_in, inputs=inputs,
                    scenarios=scs, timings=tt, regime=reg, n_reg=n_reg, twin=twin)


def _with_tolerance(scenario: Scenario, tol: float) -> Scenario:
    q = scenario.quality
    q = q.model_copy(update={"tolerance": tol}) if q is not None else Quality(tolerance=tol)
    return scenario.model_copy(update={"quality": q})


def hydraulics_scenario(scenario: Scenario, net: Network, faults: list, settings: Settings
                        ) -> tuple[Scenario, int] | None:
    """The scenario whose hydraulics every experiment of a state shares, and K; None when the
    experiments do not share one (each draws its own demand noise)."""
    base, K = experiment_base(scenario, net, faults, settings)
    if settings.uncertainty and base.uncertainty.active:
        return None
    return (_quiet(base) if not settings.uncertainty else base), K


def identify_state(scenario: Scenario, net: Network, name: str, faults: list,
                   settings: Settings) -> StateResult:
    """Identify the model of one operational state (faults held on from t = 0)."""
    t_start = time.perf_counter()
    prep = prepare_state(scenario, net, name, faults, settings)
    t0 = time.perf_counter()
    results = run_experiments(prep.scenarios, net, prep.inputs, workers=settings.workers)
    prep.timings["experiments_s"] = time.perf_counter() - t0
    return fit_state(scenario, net, prep, results, settings, t_start)


def _inflow_record(model: StateModel, X: np.ndarray, Yin: np.ndarray, usable_in: np.ndarray,
                   v_pred: np.ndarray, v_meas: np.ndarray, sp_mask: np.ndarray) -> dict:
    """The inflow fit per SETPOINT booster, plus the inflow model in the MPC regime: outlets
    the max terms predict on the output experiments (held out from the inflow fit where no
    booster passed) against the measured ones (mg/L)."""
    rec = inflow_fit(model, X, Yin, usable_in)
    dv = np.abs(v_pred - v_meas)
    for bi, bid in enumerate(model.boosters):
        if sp_mask[bi] and bid in rec:
            rec[bid]["outlet_error_output_experiments_max_mg_L"] = float(dv[:, :, bi].max())
            rec[bid]["outlet_error_output_experiments_mean_mg_L"] = float(dv[:, :, bi].mean())
    return rec


def _misfits(fit: dict, model: StateModel, name: str, horizon_steps: int, settings: Settings
             ) -> None:
    """fit['missed_nodes'] (validation past the tolerances, with the reason) and one warning
    line each in fit['warnings']."""
    t = model.terms
    gains = mean_gains(t.k, t.row, t.b, t.nominal, model.n_outputs, model.n_inputs, k_from=1,
                       k_to=model.n_steps)
    fit["missed_nodes"] = missed_nodes(model, fit, gains, horizon_steps, settings.fit_rmse_mg_L,
                                       settings.fit_max_mg_L)
    fit["warnings"] = [f"state {name}: node {n} validation RMSE {m['validation_rmse_mg_L']:.4f} "
                       f"/ max {m['validation_max_abs_mg_L']:.4f} mg/L (tolerance "
                       f"{settings.fit_rmse_mg_L:g} / {settings.fit_max_mg_L:g}): {m['reason']}; "
                       f"{m['handling']}" for n, m in fit["missed_nodes"].items()]


def fit_state(scenario: Scenario, net: Network, prep: Prepared, results: list,
              settings: Settings, t_start: float | None = None) -> StateResult:
    """Estimation, output-error calibration, model and validation of a prepared state from its
    experiment results (in :class:`Prepared` order). Long because it is one pass over the
    experiment arrays (X, V, Q) that every stage shares -- output rows with widening and
    augmentation, inflow rows, calibration (:mod:`.calibration`), validation and the fit
    record (:mod:`.diagnostics`); the stages themselves live in those modules."""
    t_start = time.perf_counter() if t_start is None else t_start
    tt = dict(prep.timings)
    name, faults, K, dt = prep.name, prep.faults, prep.K, prep.dt
    structure, design = prep.structure, prep.design
    outs, infl = structure.select(0), structure.select(1)
    B, N = len(scenario.boosters), len(scenario.monitored)
    E, E_in, n_reg = prep.n_out, prep.n_in + prep.n_reg, prep.n_reg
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
    Eo = E + E_in if settings.output_from_inflow else E
    Y = Q[:Eo, :K, :][:, :, midx]
    usable = np.ones_like(Y, dtype=bool)
    kw = dict(ridge=settings.ridge, margin=settings.residual_margin_mg_L, box=settings.box,
              free_ridge=settings.free_ridge, ridge_per_param=settings.ridge_per_param)
    eo = estimate(outs.k, outs.row, outs.b, outs.d, outs.prior, N, X[:Eo], active[:Eo], Y, usable,
                  **kw)
    widened_rows: list[int] = []
    if settings.widen_select > 0:
        outs, eo, widened_rows = _select_widen(outs, eo, N, X[:Eo], active[:Eo], Y, usable, kw,
                                               settings.widen_select,
                                               settings.widen_select_gain, K)
    n_flag = 0
    if settings.augment_reach > 0:
        # residual-driven structure augmentation: where the leave-one-out residual of a
        # (node, step) stands out, the path analysis missed a path (a switch inside the step);
        # give that step the neighbouring steps' (booster, delay +- 1) pairs and refit
        before = outs
        outs, n_flag = _augment(outs, eo.loo_rms, settings.augment_reach, K,
                                settings.augment_factor, settings.augment_floor_mg_L)
        if n_flag:
            eo = _refit_changed(before, eo, outs, lambda t: estimate(
                t.k, t.row, t.b, t.d, t.prior, N, X[:Eo], active[:Eo], Y, usable, **kw),
                kw.get("box", "scaled") != "lp")
    # inflow rows (all experiments): observed at sample k when the booster passed its inflow
    # on over step k-1
    Yin = Q[:, :K, :][:, :, bidx]
    usable_in = np.zeros_like(Yin, dtype=bool)
    usable_in[:, 1:, :] = (V[:, :-1, :] > U[:, :-1, :] + 1e-6) | (U[:, :-1, :] == 0)
    usable_in &= sp_mask
    usable_in[E + prep.n_in:E + E_in] = False   # regime runs: upstream switches are not held
    ei = estimate(infl.k, infl.row, infl.b, infl.d, infl.prior, B, X, active, Yin, usable_in,
                  ridge=settings.inflow_ridge, margin=settings.residual_margin_mg_L,
                  box=settings.box, free_ridge=settings.inflow_ridge,
                  free_prior=effective_source_max(scenario, net) * 0.5)
    # steps with no inflow observation keep the structure's prior and the sources' free level
    src = effective_source_max(scenario, net)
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
    t0 = time.perf_counter()
    noise = None if prep.twin is None else (results[prep.twin].quality[:K][:, midx]
                                            - results[0].quality[:K][:, midx])
    sigma, resid, full, meta["calibration"] = calibrate_output_error(
        box_model, outs, X[:E], active[:E], usable[:E], U[:E], Q[:E, :K, :][:, :, midx],
        settings, kw, scenario.monitored_ids, noise=noise)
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
    # (no SETPOINT booster: none can be inactive)
    fit["boosters_inactive_fraction_validation"] = float(
        np.mean((v_true > val.u + 1e-6)[:, sp_mask] & (val.u[:, sp_mask] > 0))) \
        if sp_mask.any() else 0.0
    fit["inflow_fit"] = _inflow_record(model, X, Yin, usable_in, full["v"], V[:E], sp_mask)
    fit["n_experiments"] = E
    fit["n_inflow_experiments"] = prep.n_in
    fit["n_regime_experiments"] = n_reg
    if n_reg:
        fit["regime_design"] = prep.regime.to_dict()
        fit["regime_fit"] = regime_fit(model, results[E + E_in + 1], midx)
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
    # the validation run's own resolution: EPANET merges water differing by less than this
    fit["plant_quality_tolerance_mg_L"] = quality_tolerance(scenario.quality, net)
    _misfits(fit, model, name, int(round(horizon_of(scenario, settings) / dt)), settings)
    tt["validation_s"] = time.perf_counter() - t0
    tt["total_s"] = time.perf_counter() - t_start
    return StateResult(model=model, fit=fit, timings=tt, design=design,
                       validation={"u": val.u, "y_true": y_true, "v_true": v_true, **sim})
