"""The economic objective of the RFMPC (``controller.objective: economic``): the chlorine mass
injected, from the predicted flows through the boosters.

The mass a booster adds over control step k is about Q_b(k) dt u_b(k) (FLOWPACED: exact, the
dose times the volume through the node; SETPOINT: Q_b (u_b - inflow_b) while active, of which
the QP keeps only the Q_b u_b part -- the inflow term depends on the upstream boosters and is
left out, so the cost slightly over-prices upstream SETPOINT boosters; MASS: u_b dt, Q = 1). The
QP's linear cost is that mass, normalised so that 1 mg/L on every booster over the whole
horizon costs ``weights.chlorine`` (1 by default):

    c_b(k) = w * Q_b(k) / (H * mean_k sum_b Q_b(k))

The default w = 30 is set by two limits: the cost's gradient per move (about w x 1e-4 per
mg/L and step) must stand well above OSQP's tolerance (3e-4), or the solver stops before
the inputs move (w = 1 left the benchmark's chlorine where tracking has it: 8.16 vs 8.07 kg
over 30 h); the band multipliers it induces (about w x 0.012 / gain per mg/L and 12-step slack
block on the benchmark) must stay below the exact penalty (``slack_penalty`` 3), or the QP
would rather leave the band than pay for chlorine. Measured on normal.yaml's plant over 30 h:
w = 30 gives 6.98 kg (tightened band held 0.89 of the time, tracking 0.96), 100 gives 6.75 kg (0.85), 300
gives 6.40 kg (0.78); all 100 % in band.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.models import Scenario


def booster_inflows(network, record, boosters: list[str], dt: float, n_steps: int) -> np.ndarray:
    """(n_steps, B) flow into each booster node per control step (network flow units), from a
    :class:`~dwqc_cli.plant.HydraulicRecord` (the last hydraulic step holds past its end)."""
    t = np.arange(n_steps) * dt
    idx = np.array([record.at(float(x)) for x in t], dtype=np.int64)
    flow = np.asarray(record.flow)[idx]                      # (n_steps, L)
    start, end = network.link_nodes[:, 0], network.link_nodes[:, 1]
    out = np.zeros((n_steps, len(boosters)))
    for k, b in enumerate(boosters):
        i = network.node_index(b)
        into = np.where(end == i, np.maximum(flow, 0.0), 0.0) + np.where(
            start == i, np.maximum(-flow, 0.0), 0.0)
        out[:, k] = into.sum(axis=1)
    return out


def chlorine_cost(scenario: Scenario, flows: np.ndarray, horizon: int,
                  weight: float = 1.0) -> np.ndarray:
    """(n_steps, B) the QP's cost per mg/L of each booster and control step (module docstring);
    MASS boosters (mg/min) count as a unit flow. ``flows`` from :func:`booster_inflows`."""
    q = np.asarray(flows, dtype=float).copy()
    for k, b in enumerate(scenario.boosters):
        if b.type == "MASS":
            q[:, k] = 1.0
    scale = float(np.mean(q.sum(axis=1))) if q.size else 0.0
    if scale <= 0:
        return np.zeros_like(q)
    return weight * q / (max(1, int(horizon)) * scale)


def block_cost(cost: np.ndarray, cols: np.ndarray, k0: int, blk: np.ndarray, nb: int) -> np.ndarray:
    """The linear cost of the QP's moves at step k0: sum over the horizon steps i of block j
    of cost[k0 + i, b] (held at the last row past the end), block-major (j * Bz + b)."""
    H = blk.size
    rows = np.clip(k0 + np.arange(H), 0, cost.shape[0] - 1)
    C = cost[rows][:, cols]                                  # (H, Bz)
    out = np.zeros((nb, cols.size))
    np.add.at(out, blk, C)
    return out.reshape(-1)


def state_costs(scenario: Scenario, network, predicted: dict | None, n_steps: int,
                horizon: int, weight: float = 1.0) -> dict:
    """{frozenset(active faults): (n_steps, B) chlorine cost} of every predicted operational
    state (:func:`chlorine_cost` of its flows); the fault-free state's under ``frozenset()``."""
    from dwqc_cli.errors import ScenarioError
    if not predicted:
        raise ScenarioError("the economic objective needs the predicted hydraulics",
                            field="controller.objective", fix="run through the pipeline")
    dt = float(scenario.time.control_step)
    out = {k: chlorine_cost(scenario, booster_inflows(network, rec, scenario.booster_ids, dt,
                                                      n_steps), horizon, weight)
           for k, rec in predicted.items()}
    if frozenset() not in out:
        out[frozenset()] = next(iter(out.values()))
    return out
