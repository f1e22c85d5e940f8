"""The joint reach claim checked on the plant: which node-steps one schedule is *shown* to hold.

:mod:`.lp` answers "which node-steps can the boosters hold in band, all together" on
the identified model, and its answer is only as good as the model and the LP's restrictions:

* the model can miss the plant at a node (its validation error; a tank's long memory), and the
  LP's schedule sits on the band's edges, so a small miss puts a claimed node-step out of band;
* the LP keeps every SETPOINT booster on its active piece (u >= inflow): it never considers a
  schedule in which an upstream booster raises a SETPOINT booster's inflow above its set-point
  (outlet = inflow), which may be what holds a far node (an example: docs/planning.md);
* its objective (reweighted L1 violation) is a surrogate of "most node-steps in band".

So the claim is checked on EPANET, the scenario's own plant (:func:`dwqc_cli.plant.responses.
run_schedule`): the LP's schedule is replayed, the LP solved once more with the model's miss at
that schedule added to its prediction (iterative learning, as the clairvoyant controller does)
and each node's band shrunk by that miss (its 95th percentile over the window, 5e-3 mg/L to a
fifth of the band: the LP's schedule otherwise sits on the band's edges) and, more cheaply
than any violation, kept INNER_SHARE of the band away from the shrunk edges where it can be
(:func:`.lp._joint_reach` ``inner``), that schedule
replayed too and the same once more, and the boosters held at their initial values (for generated
scenarios: the best constant dosing) run as a third candidate. The candidate whose EPANET run
holds the most node-steps of the evaluation window in band (with declared plant faults: plus its
count under them at their worst start, :mod:`.faults`; ties: the least chlorine injected) is
the *best joint schedule shown*;
its held node-steps are the ones within joint reach. Every one of them was held by one schedule
within the bounds, on the plant; every other one is named by :mod:`.service` with the
reason (out of reach per the model, the model's claim not borne out by EPANET, or held only by a
schedule that holds fewer node-steps in all). Three EPANET runs and one more LP; with declared
faults one more LP and its run, and the replays under the faults (:mod:`.faults`); cached.
Units: mg/L; control steps.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dwqc_cli.config.bands import SETPOINT_PASS_TOL

ROUNDS = 2               # LP schedules replayed: the model's, then corrected once
MARGIN_MIN = 5e-3        # mg/L: the corrected LP's band shrunk by at least this on each side
MARGIN_SHARE = 0.2       # ... and by at most this share of the band
INNER_SHARE = 0.15       # the corrected LP prefers node-steps this share of the band inside it
LP, LP_CORRECTED, CONSTANT = ("the joint LP's schedule",
                              "the joint LP's schedule corrected by EPANET replays "
                              "(their miss added, the band shrunk by it)",
                              "the boosters held at their initial values")
LP_FAULTS = ("the corrected schedule with room for the declared faults (the band raised or "
             "lowered by how far they put each node out of band)")


@dataclass(frozen=True)
class PlantReach:
    """``held`` (n_steps, n_monitored) bool: in band in EPANET under the best joint schedule
    shown (True outside the evaluation window); ``chosen``: which candidate that is;
    ``lp_held`` the same for the best LP candidate; ``lp_error`` (n_steps, n_monitored) mg/L
    EPANET minus the model at that LP's schedule (0 outside the run); ``lp_claims`` the LP's own
    in-band mask for it (the model's); ``counts`` node-steps each candidate held in the
    window."""

    held: np.ndarray
    chosen: str
    lp_held: np.ndarray
    lp_error: np.ndarray
    lp_claims: np.ndarray
    counts: dict = field(default_factory=dict)
    fault_counts: dict = field(default_factory=dict)   # candidate -> node-steps held in the
    #                                                    window under the declared faults at
    #                                                    their worst start (:mod:`.faults`;
    #                                                    empty without any; a candidate that
    #                                                    cannot win: the fewest seen until then)
    inactive: dict = field(default_factory=dict)   # SETPOINT booster -> steps it passed its
    #                                                inflow on in that LP's replay
    schedule: np.ndarray | None = None   # (K, B) the chosen schedule, scenario booster order
    response: np.ndarray | None = None   # (K+1, M) its EPANET chlorine at the monitored nodes
    constant_response: np.ndarray | None = None   # (K+1, M) the same with every booster held
    #                                                at its initial value (constant dosing)
    model_input: np.ndarray | None = None   # (K, B) what the identified model's inputs were in
    #                                          the chosen schedule's run (model_input_of)

    def summary(self) -> dict:
        """kpis.json ``joint_reach_on_plant``: which schedule, and what each candidate held."""
        out = {"best_joint_schedule": self.chosen,
               "node_steps_held_in_window": {k: int(v) for k, v in self.counts.items()},
               "lp_setpoint_inactive_steps": {k: int(v) for k, v in self.inactive.items()}}
        if self.fault_counts:
            out["node_steps_held_under_declared_faults"] = {
                k: round(float(v), 1) for k, v in self.fault_counts.items()}
        return out


def model_input_of(scenario, run) -> np.ndarray:
    """What the identified model's inputs were in a schedule's run.

    Parameters
    ----------
    scenario : Scenario
    run : dwqc_cli.plant.responses.ScheduleRun

    Returns
    -------
    (K, B) array, scenario booster order, mg/L (MASS mg/min):
    :func:`dwqc_cli.config.bands.delivered` of each step, as the closed loop's history is.
    """
    from dwqc_cli.config.bands import delivered
    applied = np.asarray(run.applied, float)
    sp = np.array([b.type == "SETPOINT" for b in scenario.boosters])
    return delivered(applied, np.asarray(run.outlet, float)[1:1 + len(applied)], sp)


def plant_reach(scenario, network, model, joint, *, cache_dir: str | Path | None = None,
                faults: tuple = ()) -> PlantReach | None:
    """The joint reach claim checked on the plant (module docstring).

    Parameters
    ----------
    scenario : Scenario
    network : Network
        The scenario's .inp read: the plant the schedules are replayed on.
    model : StateModel
        The normal state's identified model (the one ``joint`` was solved on).
    joint : JointReach or None
        :func:`.lp.joint_reach`'s result; None or unsolved: nothing to check.
    cache_dir : path, optional
        Keep the result there, keyed on the model, the plant (network, scenario), the
        joint result and ``faults``.
    faults : tuple of plant faults, optional
        Declared plant faults (:func:`.faults.declared_plant_faults` of the scenario as
        written; ``scenario`` itself is the nominal one): each candidate is also played under
        each of them at every start of :func:`.faults.fault_variants`, and the best schedule
        is the one holding the most node-steps fault-free plus under those faults at their
        worst start; with them a fourth candidate, the corrected LP with room for the faults.

    Returns
    -------
    PlantReach or None
        The best joint schedule shown and its held node-steps (bool per control step and
        monitored node); None when ``joint`` gives nothing to check.
    """
    if joint is None or not joint.solved or joint.schedule is None:
        return None
    if cache_dir is None:
        return _plant_reach(scenario, network, model, joint, faults)
    from dwqc_cli.io.cache import check_shapes, discard, make_key, open_entry, put_entry
    sc = scenario.model_dump(mode="json", exclude={"controller", "outputs", "name",
                                                   "description"}
                             | ({"hydraulics"} if scenario.hydraulics.demand_model == "DDA"
                                else set()))
    from dwqc_cli.planning.faults import FAULT_EVERY_S, fault_key
    key = make_key({"kind": "plant_reach-v11", "faults": fault_key(faults),
                    "fault_every_s": FAULT_EVERY_S, "model_sha256": model.content_sha256(),
                    "inp_sha256": network.sha256, "scenario": sc,
                    "joint": hashlib.sha256(joint.ok.tobytes() + np.ascontiguousarray(
                        joint.schedule, dtype=float).tobytes()).hexdigest(), "rounds": ROUNDS,
                        "pass_tol": SETPOINT_PASS_TOL})
    path = Path(cache_dir) / key
    if open_entry(path, key) is not None:
        try:
            with np.load(path / "plant.npz", allow_pickle=False) as z:
                grid, nb = joint.ok.shape, len(scenario.boosters)
                check_shapes(z, {"held": grid, "lp_held": grid, "lp_error": grid,
                                 "lp_claims": grid, "schedule": (None, nb),
                                 "response": (None, grid[1]),
                                 "constant_response": (None, grid[1]),
                                 "model_input": (None, nb)})
                names = [str(n) for n in z["count_names"]]
                inact = [str(n) for n in z["inactive_names"]]
                fnames = [str(n) for n in z["fault_names"]]
                return PlantReach(z["held"], str(z["chosen"]), z["lp_held"], z["lp_error"],
                                  z["lp_claims"], dict(zip(names, z["count_values"].tolist())),
                                  dict(zip(fnames, z["fault_values"].tolist())),
                                  dict(zip(inact, z["inactive_values"].tolist())),
                                  z["schedule"], z["response"], z["constant_response"],
                                  z["model_input"])
        except (OSError, ValueError, KeyError, IndexError) as exc:
            discard(path, f"cannot be read ({type(exc).__name__}: {exc})")
    got = _plant_reach(scenario, network, model, joint, faults)
    buf = io.BytesIO()
    np.savez(buf, held=got.held, chosen=got.chosen, lp_held=got.lp_held, lp_error=got.lp_error,
             lp_claims=got.lp_claims, count_names=np.array(list(got.counts), dtype=str),
             count_values=np.array(list(got.counts.values()), dtype=np.int64),
             fault_names=np.array(list(got.fault_counts), dtype=str),
             fault_values=np.array(list(got.fault_counts.values()), dtype=float),
             inactive_names=np.array(list(got.inactive), dtype=str),
             inactive_values=np.array(list(got.inactive.values()), dtype=np.int64),
             schedule=got.schedule, response=got.response,
             constant_response=got.constant_response, model_input=got.model_input)
    put_entry(path, key, lambda staging: (staging / "plant.npz").write_bytes(buf.getvalue()))
    return got


def _scenario_schedule(scenario, network, model, schedule: np.ndarray) -> np.ndarray:
    """The model's (K, B_model) schedule in scenario booster order (boosters the model does
    not have at their initial values)."""
    from dwqc_cli.planning.values import initial_values
    init = initial_values(scenario, network)
    U = np.tile(init, (schedule.shape[0], 1))
    for i, b in enumerate(scenario.booster_ids):
        if b in model.boosters:
            U[:, i] = schedule[:, model.boosters.index(b)]
    return U


def held_in_window(y: np.ndarray, band: tuple, win: np.ndarray, n_steps: int) -> np.ndarray:
    """(n_steps, M) bool: chlorine ``y`` (rows k = time k dt, mg/L) in ``band`` (lo, hi arrays)
    at the evaluation window's steps ``win``; True outside the window (and False where ``y``
    stops short of it)."""
    from dwqc_cli.config.bands import in_band
    M = y.shape[1]
    inside = np.zeros((n_steps, M), dtype=bool)
    n = min(n_steps, y.shape[0])
    inside[:n] = in_band(y[:n], *band)
    held = np.ones((n_steps, M), dtype=bool)
    held[win] = inside[win]
    return held


def constant_reach(scenario, network) -> PlantReach:
    """The plant check when the joint LP has no schedule: constant dosing (every booster at its
    initial value) is then the one schedule shown on the plant, played once (the run is the
    constant-dosing yardstick's, :func:`dwqc_cli.plant.responses.run_schedule` with ``full``).

    Parameters
    ----------
    scenario
        The scenario whose plant is played (for the plan: the nominal one).
    network
        Its network.

    Returns
    -------
    PlantReach
        ``chosen`` :data:`CONSTANT`; ``held`` its in-band mask (True outside the evaluation
        window); ``schedule`` (K, B) the initial values for the K control steps of the run,
        mg/L (MASS boosters mg/min); ``response`` = ``constant_response`` (K+1, M) its chlorine at
        the monitored nodes, mg/L; no LP fields (``lp_claims`` all False, ``lp_error`` 0).
    """
    from dwqc_cli.config.bands import band_arrays, window_steps
    from dwqc_cli.planning.values import initial_values
    from dwqc_cli.plant.responses import run_schedule
    dt = float(scenario.time.control_step)
    dur = float(scenario.time.duration if scenario.time.duration is not None
                else network.duration_s)
    K, M = int(round(dur / dt)), len(scenario.monitored_ids)
    u0 = initial_values(scenario, network)
    run = run_schedule(scenario, network, u0[None, :], full=True)
    y = np.asarray(run.chlorine, float)
    win = window_steps(scenario, dt, K)
    held = held_in_window(y, band_arrays(scenario), win, K)
    return PlantReach(held=held, chosen=CONSTANT, lp_held=held, lp_error=np.zeros((K, M)),
                      lp_claims=np.zeros((K, M), dtype=bool),
                      counts={CONSTANT: int(held[win].sum()) if win.size else 0},
                      schedule=np.tile(u0, (K, 1)), response=y, constant_response=y,
                      model_input=model_input_of(scenario, run))


def _margins(left: np.ndarray, win: np.ndarray, mon, lo: np.ndarray, hi: np.ndarray
             ) -> tuple[dict, dict]:
    """(margin, inner), node -> mg/L, for the corrected LP from what the corrected model
    still missed, ``left`` (n_steps, M) mg/L: each node's band shrunk by the miss (95th
    percentile over the window, at least MARGIN_MIN, at most MARGIN_SHARE of the band: the LP's
    schedule sits on the band's edges, where any miss puts a node out), and, more cheaply than
    any violation, INNER_SHARE of the band kept inside the edges (the plan is this schedule:
    one on the edges leaves no room for a disturbance the model did not see)."""
    margin = {n: float(np.clip(np.percentile(np.abs(left[win, j]), 95) if win.size else 0.0,
                               MARGIN_MIN, MARGIN_SHARE * (hi[j] - lo[j])))
              for j, n in enumerate(mon)}
    inner = {n: INNER_SHARE * float(hi[j] - lo[j]) for j, n in enumerate(mon)}
    return margin, inner


def _room(variants, network, U: np.ndarray, band: tuple, win: np.ndarray, margin: dict, mon
          ) -> dict | None:
    """The corrected LP's margins (node -> (low side, high side), mg/L) raised at each node by
    as much as the declared faults put it below (above) the band under schedule ``U``
    (:func:`.faults.fault_deficits`), each by at most MARGIN_SHARE of the band; None where the
    faults put no node out."""
    from dwqc_cli.planning.faults import fault_deficits
    lo, hi = band
    below, above = fault_deficits(variants, network, U, band, win)
    if not (below.any() or above.any()):
        return None
    cap = MARGIN_SHARE * (hi - lo)
    return {n: (margin[n] + min(below[j], cap[j]), margin[n] + min(above[j], cap[j]))
            for j, n in enumerate(mon)}


def _under_faults(variants, network, counts: dict, schedules: dict, held_of) -> dict:
    """Each candidate's fewest node-steps in band under the declared faults' replays
    (:func:`.faults.held_under_faults`; {} without any), the constant dosing first, then by
    fault-free count: a candidate's replays stop once its fault-free count plus its fewest so
    far is below the best score yet (it cannot be the plan)."""
    from dwqc_cli.planning.faults import held_under_faults
    if not variants:
        return {}
    out, best = {}, -np.inf
    for name in sorted(counts, key=lambda k: (k != CONSTANT, -counts[k])):
        out[name] = held_under_faults(variants, network, schedules[name], held_of,
                                      floor=best - counts[name])
        best = max(best, counts[name] + out[name])
    return {k: out[k] for k in counts}


def _plant_reach(scenario, network, model, joint, faults=()) -> PlantReach:
    """Replay, learn once, compare with the initial values (and under ``faults``); uncached.
    Long because the LP rounds, the round with room for the faults and the choice share the
    replays' records (``lp``, ``runs_inactive``, ``runs_input``) through its closures."""
    from dwqc_cli.planning.lp import _joint_reach, REWEIGHT, TOL_MG_L
    from dwqc_cli.planning.values import initial_values
    from dwqc_cli.config.bands import band_arrays, window_steps
    from dwqc_cli.plant.responses import run_schedule
    from dwqc_cli.planning.faults import fault_variants
    mon = scenario.monitored_ids
    n_steps, M = joint.ok.shape
    dt = float(model.control_step_s)
    win = window_steps(scenario, dt, n_steps)
    lo, hi = band_arrays(scenario)
    rows = [model.nodes.index(n) if n in model.nodes else -1 for n in mon]
    sp_cols = [i for i, b in enumerate(scenario.boosters) if b.type == "SETPOINT"]
    variants = fault_variants(scenario, faults, dt, win)

    def held_by(U, full=False):
        run = run_schedule(scenario, network, U, mon, full=full)
        passed = run.outlet[1:1 + len(run.applied)] > run.applied + SETPOINT_PASS_TOL
        runs_inactive.append({scenario.booster_ids[i]: int(passed[:, i].sum())
                              for i in sp_cols if passed[:, i].any()})
        runs_input.append(model_input_of(scenario, run))
        runs_kg.append(float(np.sum(run.mass_kg)))
        return held_in_window(run.chlorine, (lo, hi), win, n_steps), run.chlorine

    def count(h):
        return int(h[win].sum()) if win.size else 0

    def replay(cur, name):          # an LP round's schedule on the plant, and the model's miss
        U = _scenario_schedule(scenario, network, model, cur.schedule)
        held, y = held_by(U)
        ym = model.simulate(cur.schedule)                 # y(0..K) on the model
        err = np.zeros((n_steps, M))
        n = min(n_steps, y.shape[0], ym.shape[0])
        for j, r in enumerate(rows):
            if r >= 0:
                err[:n, j] = y[:n, j] - ym[:n, r]
        lp.append((held, err, cur.ok, U, y))
        names.append(name)
        return err.copy()

    runs_inactive: list[dict] = []            # per replay: SETPOINT booster -> steps passed on
    runs_input: list[np.ndarray] = []         # per replay: the model's inputs (model_input_of)
    runs_kg: list[float] = []                 # per replay: chlorine injected, kg
    lp, names = [], []                # (held, error, claims, schedule, response) per LP round
    cur, off, margin = joint, np.zeros((joint.schedule.shape[0], model.n_outputs)), None
    for i in range(ROUNDS):
        left = replay(cur, LP if i == 0 else f"{LP_CORRECTED} x{i}")
        if i == ROUNDS - 1:
            break
        # what the corrected model still missed: added to the correction, and the band shrunk
        S = cur.schedule
        for j, r in enumerate(rows):
            if r >= 0:
                left[1:S.shape[0] + 1, j] -= off[:, r]
                off[:, r] += left[1:S.shape[0] + 1, j]
        margin, inner = _margins(left, win, mon, lo, hi)
        cur = _joint_reach(scenario, model, TOL_MG_L, REWEIGHT, offset=off, margin=margin,
                           inner=inner)
        if not cur.solved or cur.schedule is None:
            break
    room = (_room(variants, network, lp[-1][3], (lo, hi), win, margin, mon)
            if variants and margin is not None and len(lp) == ROUNDS else None)
    if room is not None:          # the corrected LP again, with room for the declared faults
        cur = _joint_reach(scenario, model, TOL_MG_L, REWEIGHT, offset=off, margin=room,
                           inner=inner)
        if cur.solved and cur.schedule is not None:
            replay(cur, LP_FAULTS)
    U0 = np.tile(initial_values(scenario, network), (joint.schedule.shape[0], 1))
    const, y0 = held_by(U0, full=True)      # (the constant-dosing yardstick's run, shared)
    counts = {nm: count(h[0]) for nm, h in zip(names, lp)} | {CONSTANT: count(const)}
    fcounts = _under_faults(variants, network, counts, dict(zip(names, [h[3] for h in lp]))
                            | {CONSTANT: U0}, lambda y: count(
                                held_in_window(y, (lo, hi), win, n_steps)))
    score = {k: counts[k] + fcounts.get(k, 0.0) for k in counts}
    kg = dict(zip(names, runs_kg)) | {CONSTANT: runs_kg[-1]}
    # ties: the least chlorine (where the constant dose holds as much, it is the plan)
    chosen = max(score, key=lambda k: (score[k], -kg[k]))
    # the LP candidate reported (lp_held, lp_error, ...): the plan, or the best fault-free
    best_lp = names.index(chosen) if chosen in names else max(
        range(len(lp)), key=lambda i: counts[names[i]])
    c = chosen == CONSTANT
    return PlantReach(held=const if c else lp[best_lp][0], chosen=chosen, lp_held=lp[best_lp][0],
                      lp_error=lp[best_lp][1], lp_claims=lp[best_lp][2], counts=counts,
                      fault_counts=fcounts, inactive=runs_inactive[best_lp],
                      schedule=U0 if c else lp[best_lp][3], response=y0 if c else lp[best_lp][4],
                      constant_response=y0, model_input=runs_input[-1 if c else best_lp])
