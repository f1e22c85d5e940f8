"""The clairvoyant yardstick: the best open-loop booster schedule for the scenario's own plant,
knowing its future exactly (demands, decay, faults, the uncertainty realisation).

Built from EPANET's responses of that very plant, never from identified models
(:func:`dwqc_cli.plant.responses.booster_responses`: one run per booster and move block), then
two LPs over the whole run (HiGHS):

1. least band violation: min sum_r s_r, lo_r - s_r <= y_r(v) <= hi_r + s_r, s >= 0, over the
   node-steps r from the evaluation window's start to the run's end (L1, mg/L x node-steps),
   u_min <= v <= u_max;
2. then least chlorine: min w_m sum_r t_r + c'v + w_du sum |dv| with the band violation held
   at its optimum (+1e-6 relative), t the violation of the band shrunk by ``margin`` on both
   sides (a small safety zone: EPANET's default quality tolerance, 0.01 mg/L), c the mass
   injected per unit
   of move (all boosters together, from EPANET's source mass), w_du a small move penalty.

Moves are blocked (``block_steps`` control steps per free move, 1 h by default): the schedule is
the best one with hourly moves, which keeps the experiments at 1 + B x hours runs.

Each LP's schedule is replayed in EPANET and the LPs are solved again with what the replay
taught (``replay_rounds`` more rounds at most, stopping when the replay holds every row in
band and the corrected map is within 2e-3 mg/L of it; the best round is kept, by the replay's in-band share over the evaluation window, then
chlorine): the map's error at that schedule is added to the next prediction (iterative
learning: EPANET's quality tolerance and the tanks' fixed sources are not linear), and
SETPOINT boosters (outlet = max(setpoint, inflow)) are handled as the identification handles
them: the responses are those of the regime in which every SETPOINT booster is active, and the
schedule is kept there by bounds u_bj >= inflow + ``active_margin``, every step at which a
booster passed a higher inflow on in a replay raising that move's bound to the inflow seen plus
the margin. This is an approximation: a bound learned in one replay stays when upstream
changes later lower the inflow (it may cost chlorine, never the band the replay shows); steps
still inactive in the kept round are counted (``inactive_steps``). With FLOWPACED/MASS boosters
the map is exact up to EPANET's quality tolerance (the replay reproduces the prediction).
``predicted`` is always the map's own prediction, without the learned correction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from dwqc_cli.config.bands import SETPOINT_PASS_TOL, band_arrays, in_band
from dwqc_cli.config.checks import evaluation_window
from dwqc_cli.config.models import Scenario
from dwqc_cli.planning.values import initial_values
from dwqc_cli.errors import SolverError
from dwqc_cli.plant.responses import BoosterResponses, ScheduleRun, booster_responses, run_schedule
from dwqc_cli.solver import solve_lp

DEFAULT_BLOCK_S = 3600.0     # one free move per booster and hour
LEARNED_TOL = 2e-3           # mg/L: the corrected map this close to the replay: stop learning


@dataclass(frozen=True)
class ClairvoyantResult:
    """The clairvoyant schedule and what it does.

    ``schedule`` (K, B) booster values per control step (scenario booster order); ``times``
    (K+1,) s; ``nodes``; ``predicted`` (K+1, N) chlorine the EPANET responses predict;
    ``replayed`` (K+1, N) chlorine of the schedule played in EPANET (the truth; None when not
    replayed); ``in_window`` (K+1,) the evaluation window; ``in_band`` (K+1, N) replayed (else
    predicted) chlorine within the band; ``lo``/``hi`` (N,) the band; ``violation_mg_L`` the
    optimal L1 band violation the LP found (mg/L x node-steps in the window); ``predicted_kg``
    / ``replayed_kg`` chlorine injected; ``inactive_steps`` SETPOINT booster-steps still
    inactive in the replay; ``iterations`` LP-replay rounds; ``responses`` the EPANET map."""

    schedule: np.ndarray
    times: np.ndarray
    nodes: tuple[str, ...]
    predicted: np.ndarray
    replayed: np.ndarray | None
    in_window: np.ndarray
    in_band: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    violation_mg_L: float
    predicted_kg: float
    replayed_kg: float | None
    inactive_steps: int
    iterations: int
    block_steps: int
    responses: BoosterResponses = field(repr=False)
    bounds: np.ndarray | None = field(default=None, repr=False)   # (J*B, 2) the moves' bounds

    def reachable(self) -> tuple[np.ndarray, np.ndarray]:
        """(y_min, y_max) (K+1, N): the lowest and highest chlorine any schedule within the
        moves' bounds reaches at each node-step, each node-step on its own (closed form: the
        map is affine in the moves and the bounds are a box). A node-step whose range misses
        the band is one no schedule can hold. For SETPOINT boosters the lower bounds are the
        learned inflow bounds (the map holds only there), so y_min is that regime's."""
        r = self.responses
        G = r.G
        c0 = r.base.chlorine - G @ r.v0
        lo_v, hi_v = self.bounds[:, 0], self.bounds[:, 1]
        pos, neg = np.maximum(G, 0.0), np.minimum(G, 0.0)
        return c0 + pos @ lo_v + neg @ hi_v, c0 + pos @ hi_v + neg @ lo_v

    def holdable(self) -> np.ndarray:
        """(K+1, N) bool: some schedule within the bounds puts this node-step in band."""
        y_min, y_max = self.reachable()
        return (y_max >= self.lo - 1e-9) & (y_min <= self.hi + 1e-9)

    @property
    def in_band_fraction(self) -> float:
        """Share of the window's node-steps in band (replayed, else predicted)."""
        return float(self.in_band[self.in_window].mean()) if self.in_window.any() else float("nan")

    @property
    def predicted_in_band(self) -> np.ndarray:
        return (self.predicted >= self.lo - 1e-6) & (self.predicted <= self.hi + 1e-6)

    def replay_rmse(self) -> float | None:
        """RMSE (mg/L) between replayed and predicted chlorine over the window."""
        if self.replayed is None:
            return None
        e = (self.replayed - self.predicted)[self.in_window]
        return float(np.sqrt(np.mean(e ** 2)))

    def summary(self) -> dict:
        return {"in_band_fraction": self.in_band_fraction,
                "predicted_in_band_fraction": float(self.predicted_in_band[self.in_window].mean()),
                "violation_mg_L_node_steps": self.violation_mg_L,
                "predicted_chlorine_kg": self.predicted_kg, "replayed_chlorine_kg": self.replayed_kg,
                "replay_rmse_mg_L": self.replay_rmse(), "setpoint_inactive_steps": self.inactive_steps,
                # False: the kept schedule lets SETPOINT boosters pass a higher inflow on, where
                # the map (and its predicted chlorine and mass) does not hold; the replay does
                "map_regime_held": self.inactive_steps == 0,
                "iterations": self.iterations, "move_block_steps": self.block_steps,
                "epanet_runs": 1 + int(self.responses.G.shape[2])}


def _lp(resp: BoosterResponses, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray,
        bounds: np.ndarray, margin: float, offset: np.ndarray | None = None
        ) -> tuple[np.ndarray, float]:
    """The two LPs of the module docstring on the map plus ``offset`` (K+1, N); returns (v,
    optimal band violation)."""
    Kp1, N, P = resp.G.shape
    G = resp.G[rows].reshape(-1, P)
    G = np.where(np.abs(G) < 1e-7, 0.0, G)
    c0 = (resp.base.chlorine[rows] - (resp.G[rows] @ resp.v0)).reshape(-1)
    if offset is not None:
        c0 = c0 + offset[rows].reshape(-1)
    lo_r, hi_r = np.tile(lo, rows.size), np.tile(hi, rows.size)
    R = G.shape[0]
    Gs, I = sp.csr_matrix(G), sp.identity(R, format="csr")
    Zr = sp.csr_matrix((R, R))
    # stage 1: x = [v, s]
    A1 = sp.vstack([sp.hstack([-Gs, -I]), sp.hstack([Gs, -I])], format="csr")
    b1 = np.concatenate([c0 - lo_r, hi_r - c0])
    bnd_v = [tuple(b) for b in bounds]
    ok, x, f1 = solve_lp(np.concatenate([np.zeros(P), np.ones(R)]), A1, b1,
                         bnd_v + [(0, None)] * R)
    if not ok:
        raise SolverError("clairvoyant LP (band violation) infeasible: check the booster bounds")
    # stage 2: x = [v, s, t, d]
    B = resp.delta.size
    J = P // B
    Dm = (sp.identity(P, format="csr") - sp.eye(P, P, -B, format="csr")).tocsr()
    Dm = Dm[B:] if J > 1 else sp.csr_matrix((0, P))
    nd = Dm.shape[0]
    Zd = lambda r, c: sp.csr_matrix((r, c))  # noqa: E731
    Id = sp.identity(nd, format="csr")
    A2 = sp.vstack([
        sp.hstack([-Gs, -I, Zr, Zd(R, nd)]), sp.hstack([Gs, -I, Zr, Zd(R, nd)]),
        sp.hstack([-Gs, Zr, -I, Zd(R, nd)]), sp.hstack([Gs, Zr, -I, Zd(R, nd)]),
        sp.hstack([Dm, Zd(nd, 2 * R), -Id]), sp.hstack([-Dm, Zd(nd, 2 * R), -Id]),
        sp.hstack([Zd(1, P), sp.csr_matrix(np.ones((1, R))), Zd(1, R + nd)]),
    ], format="csr")
    b2 = np.concatenate([c0 - lo_r, hi_r - c0, c0 - (lo_r + margin), (hi_r - margin) - c0,
                         np.zeros(2 * nd), [f1 * (1 + 1e-6) + 1e-7]])
    mass = resp.mass_per_unit
    scale = max(float(np.sum(np.abs(mass))), 1e-12)
    cost = np.concatenate([mass / scale, np.zeros(R), np.ones(R), np.full(nd, 0.01 / max(P, 1))])
    ok, x2, _ = solve_lp(cost, A2, b2, bnd_v + [(0, None)] * (2 * R + nd))
    v = x2[:P] if ok else x[:P]
    return np.clip(v, bounds[:, 0], bounds[:, 1]), float(f1)


def _rounds(scenario, network, resp, rows, in_win, lo, hi, umin, umax, sp_mask, margin,
            active_margin, rounds, replay):
    """LP, replay, learn; the best round by the replay's in-band share over the window, then
    the least chlorine: (v, band violation, replay, inactive steps, round, lower bounds)."""
    B = sp_mask.size
    lower = umin.copy()
    offset = np.zeros_like(resp.base.chlorine)
    best, best_key = None, None
    for it in range(rounds):
        v, f1 = _lp(resp, rows, lo, hi, np.column_stack([lower, umax]), margin, offset)
        if not replay:
            return v, f1, None, 0, it + 1, lower.copy()
        run = run_schedule(scenario, network, resp.schedule(v), list(resp.base.nodes))
        out_next = run.outlet[1:1 + len(run.applied)]
        bad = sp_mask[None, :] & (out_next > run.applied + SETPOINT_PASS_TOL)
        y = run.chlorine
        inside = in_band(y, lo, hi)
        key = (float(inside[in_win].mean()) if in_win.any() else 0.0, -float(run.mass_kg.sum()))
        if best_key is None or key > best_key:
            best, best_key = (v, f1, run, int(bad.sum()), it + 1, lower.copy()), key
        err = float(np.abs(y - resp.predict(v) - offset)[rows].max()) if rows.size else 0.0
        if not bad.any() and inside[rows].all() and err < LEARNED_TOL:
            break                        # nothing left to learn: the corrected map is right
        if bad.any():                    # first the SETPOINT regime, uncorrected
            k_idx, b_idx = np.nonzero(bad)
            np.maximum.at(lower, resp.block_of[k_idx] * B + b_idx,
                          out_next[k_idx, b_idx] + active_margin)
            lower = np.minimum(lower, umax)
        else:
            # what the affine map missed at this schedule (EPANET's quality tolerance, the
            # tanks' fixed sources): the next LP corrects by it (iterative learning)
            offset = y - resp.predict(v)
    return best


def clairvoyant_schedule(scenario: Scenario, network, *, block_steps: int | None = None,
                         nodes: list[str] | None = None, margin: float = 0.01,
                         active_margin: float = 0.005, replay_rounds: int = 4,
                         replay: bool = True, window: tuple[float, float] | None = None,
                         workers: int | None = None,
                         responses: BoosterResponses | None = None) -> ClairvoyantResult:
    """The clairvoyant schedule of ``scenario``'s plant (module docstring).

    ``block_steps``: control steps per free move (default 1 h); ``nodes``: where the band is
    held (default the monitored nodes; any node ids, e.g. every junction, use the scenario's
    default band); ``margin``: the band shrunk by this for the chlorine stage (mg/L);
    ``window``: (start, end) s of the node-steps the LPs hold in band, default the evaluation
    window's start to the run's end (the in-band share is over the evaluation window);
    ``replay``: play each LP's schedule in EPANET and learn from it, ``replay_rounds`` more
    rounds at most (False: one LP on the map, nothing replayed);
    ``responses``: reuse measured responses (same nodes and blocking)."""
    dt = float(scenario.time.control_step)
    m = int(block_steps or max(1, round(DEFAULT_BLOCK_S / dt)))
    base = initial_values(scenario, network)
    resp = responses or booster_responses(scenario, network, base, m, nodes, workers=workers)
    nodes = list(resp.base.nodes)
    times = resp.base.times
    duration = float(scenario.time.duration or network.duration_s)
    start, end = evaluation_window(scenario, duration)
    in_win = (times >= start - 1e-9) & (times <= end + 1e-9)
    # the LP holds the band from the window's start to the run's end (not only to the
    # window's end: the boosters would stop dosing there), unless told otherwise
    r0, r1 = window if window is not None else (start, times[-1])
    rows = np.nonzero((times >= r0 - 1e-9) & (times <= r1 + 1e-9))[0]
    lo, hi = band_arrays(scenario, nodes)
    J = resp.n_blocks
    umin = np.tile([b.u_min for b in scenario.boosters], J)
    umax = np.tile([b.u_max for b in scenario.boosters], J)
    sp_mask = np.array([b.type == "SETPOINT" for b in scenario.boosters])
    best = _rounds(scenario, network, resp, rows, in_win, lo, hi, umin, umax, sp_mask, margin,
                   active_margin, 1 + max(0, int(replay_rounds)) if replay else 1, replay)
    v, f1, run, inactive, it, lower = best
    U = resp.schedule(v)
    pred = resp.predict(v)
    y = run.chlorine if run is not None else pred
    held = in_band(y, lo, hi)
    return ClairvoyantResult(
        schedule=U, times=times, nodes=tuple(nodes), predicted=pred,
        replayed=None if run is None else run.chlorine, in_window=in_win, in_band=held,
        lo=lo, hi=hi, violation_mg_L=f1, predicted_kg=resp.predicted_mass_kg(v),
        replayed_kg=None if run is None else float(run.mass_kg.sum()), inactive_steps=inactive,
        iterations=it, block_steps=m, responses=resp,
        bounds=np.column_stack([lower, umax]))
