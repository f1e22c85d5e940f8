"""A zone (the boosters a controller drives and the monitored nodes it keeps in band) and the
numbers its QP needs, taken from the scenario and the controller settings."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dwqc_cli.config.bands import window_steps
from dwqc_cli.config.models import RFMPCSettings, Scenario


@dataclass(frozen=True)
class Zone:
    """A zone controller's scope: the boosters it drives and the monitored nodes it keeps in
    band (ids as in the .inp)."""

    name: str
    boosters: tuple[str, ...]
    nodes: tuple[str, ...]


@dataclass(frozen=True)
class ZoneSettings:
    """Numbers a zone QP needs (all concentrations mg/L, horizons in control steps)."""

    horizon: int = 288
    control_horizon: int = 288
    move_blocking: int = 1
    head_blocking: int = 0              # steps per move over the first head_steps (0: move_blocking)
    head_steps: int = 0
    u_min: np.ndarray | None = None     # (Bz,)
    u_max: np.ndarray | None = None     # (Bz,)
    band_lo: np.ndarray | None = None   # (Nz,) untightened band
    band_hi: np.ndarray | None = None
    safety_zone: np.ndarray | None = None  # (Nz,) tightening each side
    reference: np.ndarray | None = None  # (Nz,)
    node_weights: np.ndarray | None = None  # (Nz,) tracking weight
    du_weight: float = 1.0
    u_weight: float = 0.0               # weight on (u - u_nominal or the plan)^2 per move block
    u_nominal: np.ndarray | None = None  # (Bz,) mg/L; default the middle of [u_min, u_max]
    # feedforward plan (controller.feedforward): the anchor per control step (K, Bz; booster
    # units) and the tracking reference per step (K+1, Nz, row k = y(k), mg/L); None: u_nominal
    # and reference above
    u_plan: np.ndarray | None = None
    ref_plan: np.ndarray | None = None
    # the levels each step's band rows admit because the plan's EPANET chlorine reaches them
    # (K+1, Nz, mg/L; low side, high side): inside the band where it lies in the safety zone,
    # unclipped in the warm-up before the evaluation window (the plan was shown on the plant)
    plan_lo: np.ndarray | None = None
    plan_hi: np.ndarray | None = None
    slack_penalty: float = 3.0
    active_penalty: float = 30.0        # per mg/L of active-booster constraint relaxation
    slack_quadratic: float = 10.0
    active_margin: float = 0.005
    active_constraints: bool = True
    slack_blocking: int = 12
    prune: float = 1e-2
    band_full: int | None = None        # steps with band rows at every step (None: the horizon)
    band_every: int = 1                 # band rows every so many steps after band_full
    active_grid: bool = True            # SETPOINT active rows on the band steps (else every step)
    solver: dict = field(default_factory=dict)
    # economic objective: linear cost per mg/L of each booster per control step (n_steps, Bz)
    # (dwqc_cli.control.economic.chlorine_cost); None: the tracking objective
    chlorine_cost: np.ndarray | None = None


def _plan_rows(scenario: Scenario, zone: Zone, plan, cols: list, dt: float, ref: np.ndarray,
               lo: np.ndarray, hi: np.ndarray, faulted: bool) -> tuple:
    """(u_plan, ref_plan, plan_lo, plan_hi) of :func:`zone_settings` (its ``plan`` and
    ``faulted``): the anchor, the reference and the levels the band rows admit."""
    u_plan = np.asarray(plan.u if plan.u_model is None else plan.u_model, float)[:, cols]
    rows = [scenario.monitored_ids.index(n) for n in zone.nodes]
    y = np.asarray(plan.y, float)[:, rows]
    y = np.where(np.isfinite(y), y, ref)
    if faulted:
        # the plan's inputs were judged under the declared faults (planning.faults), its
        # response is the fault-free flows': the anchor stays, the reference is the band's
        return u_plan, np.broadcast_to(ref, y.shape).copy(), None, None
    first = window_steps(scenario, dt, y.shape[0])
    warm = (np.arange(y.shape[0]) < (first[0] if first.size else 0))[:, None]
    return (u_plan, np.where(warm, y, np.clip(y, lo, hi)), np.where(warm, y, np.maximum(y, lo)),
            np.where(warm, y, np.minimum(y, hi)))


def zone_settings(scenario: Scenario, c: RFMPCSettings, zone: Zone,
                  eps_by_node: dict[str, float], chlorine_cost: np.ndarray | None = None,
                  plan=None, faulted: bool = False) -> ZoneSettings:
    """The zone QP's numbers from the scenario (bands, bounds, initial values) and the
    controller settings.

    Parameters
    ----------
    scenario : Scenario
    c : RFMPCSettings
        The controller settings (horizons, blocking, weights, solver tolerance).
    zone : Zone
        The boosters and monitored nodes of this QP.
    eps_by_node : dict of str to float
        The resolved safety zone, mg/L per node (the band tightened by it on each side).
    chlorine_cost : (n_steps, B) array, optional
        Scenario booster order; with ``objective: economic`` the cost is that chlorine (no
        tracking, no input anchor) plus the move penalty.
    plan : dwqc_cli.control.inputs.Plan, optional
        The anchor follows its model inputs (``u_model``: a SETPOINT booster that passed a
        higher inflow on is anchored at that outlet, not at a set-point below it, which would
        pull the boosters upstream down) and the reference its EPANET response, clipped into
        the node's band from the evaluation window's first step on and unclipped before it
        (the warm-up, whose band the scenario does not judge: the plan's dosing there sets up
        the window), not with ``objective: economic``.
    faulted : bool
        A fault state's QP: the anchor is still the plan's inputs (they were judged under the
        declared faults) but the reference is the band's, not the plan's fault-free response
        (no plan band rows either); the anchor's weight is :meth:`Weights.of_state` of a
        fault state (``weights.u_fault``, default ``weights.u``).

    Returns
    -------
    ZoneSettings
        Concentrations in mg/L, horizons and blocking in control steps; ``u_nominal`` (the
        input anchor without a plan) is each booster's ``initial``, else 0.3 mg/L clipped to
        its bounds.
    """
    dt = float(scenario.time.control_step)
    bmap = {b.node: b for b in scenario.boosters}
    lo = np.array([scenario.band_of(n).low for n in zone.nodes])
    hi = np.array([scenario.band_of(n).high for n in zone.nodes])
    ref = np.full(len(zone.nodes), np.nan) if c.reference is None else np.full(len(zone.nodes), c.reference)
    ref = np.where(np.isnan(ref), (lo + hi) / 2, ref)
    w = np.array([c.weights.tracking * c.weights.nodes.get(n, 1.0) for n in zone.nodes])
    economic = c.objective == "economic"
    if economic and chlorine_cost is None:
        raise ValueError("objective economic needs the chlorine cost (predicted flows)")
    cols = [scenario.booster_ids.index(b) for b in zone.boosters]
    tol = c.solver_tolerance
    eps = np.array([eps_by_node[n] for n in zone.nodes])
    u_plan = ref_plan = plan_lo = plan_hi = None
    if plan is not None and not economic:
        u_plan, ref_plan, plan_lo, plan_hi = _plan_rows(scenario, zone, plan, cols, dt, ref,
                                                        lo, hi, faulted)
    return ZoneSettings(
        horizon=int(round(c.prediction_horizon / dt)),
        control_horizon=int(round(c.control_horizon / dt)),
        move_blocking=c.moves_every(dt),
        head_blocking=c.head_blocking,
        head_steps=int(round(c.head_span / dt)),
        u_min=np.array([bmap[b].u_min for b in zone.boosters]),
        u_max=np.array([bmap[b].u_max for b in zone.boosters]),
        band_lo=lo, band_hi=hi, safety_zone=eps, u_plan=u_plan, ref_plan=ref_plan,
        plan_lo=plan_lo, plan_hi=plan_hi,
        reference=ref, node_weights=0.0 * w if economic else w, du_weight=c.weights.du,
        slack_penalty=c.slack_penalty, u_weight=0.0 if economic else c.weights.of_state(
            faulted),
        chlorine_cost=np.asarray(chlorine_cost)[:, cols] if economic else None,
        u_nominal=np.array([bmap[b].initial if bmap[b].initial is not None
                            else min(max(0.3, bmap[b].u_min), bmap[b].u_max) for b in zone.boosters]),
        active_margin=c.active_margin, slack_blocking=c.slack_blocking,
        band_full=int(round(c.band_full / dt)), band_every=max(1, int(round(c.band_every / dt))),
        # no Ruiz scaling: it is redone on every matrix update (CHANGELOG.md, 2026-12-13 19:02)
        solver={"eps_abs": tol, "eps_rel": 10 * tol, "scaling": 0}, prune=1e-3)
