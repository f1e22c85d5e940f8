"""Identification settings: every knob of :mod:`.pipeline`, part of the model cache key."""

from __future__ import annotations

from dataclasses import dataclass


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
    held-out excess, and scaled by ``error_factor``. ``design_center``: each SETPOINT booster's
    low design level is at least its operating level (the constant that puts its nodes
    mid-band per the structure's gains, :func:`.regime.operating_levels`) - amplitude/2;
    ``design_cap`` also keeps it at most + amplitude/2 (see :func:`.experiments.ladder_levels`).
    ``output_from_inflow``: the output rows are also fitted on the inflow experiments (their
    pass-through blocks put boosters below their inflow: the regime a constant near the
    sources' level runs in; the regressors are the measured outlets either way). With the
    scenario's real sources the output design alone excites only above the inflow, and the
    model extrapolates: net3_rfmpc at a constant 0.3 mg/L, mean bias 0.017 -> <= 0.01 mg/L. ``fit_rmse_mg_L`` /
    ``fit_max_mg_L``: a monitored node whose validation RMSE or max error exceeds them is listed
    in fit.json's ``missed_nodes`` with the reason, and warned about.
    ``n_regime_experiments``: experiments around each booster's operating level (its
    ``initial``, else the design centre) where the ladder does not cover it, fitted like the
    inflow experiments' outputs, plus one run at the constant levels checked in fit.json's
    ``regime_fit``; 0 (off) leaves the cache key as it was. ``regime_hold_s``: each regime
    level is held this long (s): a booster that passes its inflow part of the time sees the
    upstream boosters' switches arrive inside a control step, and the sampled outlet then
    misrepresents the step (on the thesis benchmark, 14 h, holds of one step: validation RMSE
    0.004 -> 0.010 mg/L; 4 h holds: 0.004, and the model at the constant 0.3 mg/L improves,
    RMSE 0.0058 -> 0.0048, max 0.141 -> 0.076 mg/L). ``experiment_tolerance_mg_L``: EPANET's
    quality tolerance (mg/L) in the estimation experiments where the plant's is coarser, with
    a twin of output experiment 0 at the plant's tolerance whose difference (the plant's
    segment merging) widens the output-error bound; None: the plant's, no twin
    (docs/identification.md)."""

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
    design_center: bool = True
    design_cap: bool = False
    output_from_inflow: bool = True
    fit_rmse_mg_L: float = 0.005
    fit_max_mg_L: float = 0.02
    n_regime_experiments: int = 0
    regime_hold_s: float = 14400.0
    experiment_tolerance_mg_L: float | None = None

    def key(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "workers"}
        if not self.n_regime_experiments:     # off: the key (and the caches) of before
            d.pop("n_regime_experiments")
            d.pop("regime_hold_s")
        if self.experiment_tolerance_mg_L is None:
            d.pop("experiment_tolerance_mg_L")
        return d
