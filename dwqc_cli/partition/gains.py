"""Step gains of candidate booster locations (booster selection, scenario generation): the
gain on each target of a constant unit injection at each candidate, per control step."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dwqc_cli.config.models import Quality
from dwqc_cli.hydraulics import OperationalState
from dwqc_cli.partition.kernel import DEFAULT_PRUNE, DENSE_MAX_CANDIDATES, propagate
from dwqc_cli.partition.reach import reach
from dwqc_cli.partition.tracking import choose_tau, masking_nodes
from dwqc_cli.partition.transport import link_transport, reaction_coefficients
from dwqc_cli.plant import Network


def step_gains(network: Network, state: OperationalState, candidates: Sequence[str],
               targets: Sequence[str], *, control_step_s: float | None = None,
               tau_s: float | None = None, quality: Quality | None = None,
               acting_alone: bool = True, prune: float = DEFAULT_PRUNE,
               dense: bool = True) -> np.ndarray:
    """(C, n_targets, n_steps) gains of a constant unit injection at each candidate node, one
    column per candidate (cheap: no injection-step index). ``acting_alone`` treats candidates
    as FLOWPACED (additive, no masking of one another: thesis 3.4.1.1 superposition).

    Runs on the dense per-booster route (:func:`dwqc_cli.partition.reach.reach` without
    tracking: no pruning, linear in levels, candidates in batches of 64 columns so memory stays
    ring x nodes x 64); ``dense=False`` keeps the older sparse propagation (one sparse column
    per candidate, pruned at ``prune``)."""
    dt = float(control_step_s or state.control_step_s)
    horizon = state.record.times[-1] + state.record.durations[-1]
    n_steps = int(np.floor(horizon / dt + 1e-9))
    ids = tuple(str(c) for c in candidates)
    tps = tuple("FLOWPACED" if acting_alone else "SETPOINT" for _ in ids)
    if dense and len(ids) <= DENSE_MAX_CANDIDATES:
        r = reach(network, state, ids, targets, dt, n_steps, tau_s=tau_s, booster_types=tps,
                  quality=quality, track=False)
        return r.gain[:, :, 1:].astype(np.float64)
    q = quality if quality is not None else state.quality
    tau, ratio = choose_tau(dt, tau_s)
    tr = link_transport(network, state, tau, n_steps * dt, q)
    _, _, tank_kb = reaction_coefficients(network, q)
    masked = masking_nodes(network, ids, q)
    rows = np.array([network.node_index(t) for t in targets], dtype=np.int64)

    def col_of(b: np.ndarray, k: np.ndarray) -> np.ndarray:
        return b

    samples = propagate(network, tr, ids, tps, masked, tank_kb, n_cols=len(ids), col_of=col_of,
                        dt=dt, sample_every=ratio, rows=rows, prune=prune)
    g = np.zeros((len(ids), len(rows), len(samples)))
    for m, (row, col, val) in enumerate(samples):
        np.add.at(g[:, :, m], (col, row), val)
    # a candidate that is a target node itself sees its own injection fully
    for c, cid in enumerate(ids):
        for n, tid in enumerate(targets):
            if cid == str(tid):
                g[c, n, :] += 1.0
    return g
