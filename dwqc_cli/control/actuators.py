"""Boosters that pass no water hold their set-point.

A booster doses the water that flows through its node. While every link at that node is still
(its pump stopped, its mains closed by a fault) a new set-point acts on nothing now, but an MPC
whose model does not know it (the normal-state model running through a fault; a pump that runs
to a schedule other than the model's) can keep moving it on a gain that is not there, and the
value it ends on reaches the network all at once when the water moves again. On Net3 (generated
4/10) booster 10 sits at the Lake pump, which stops at 15 h: the MPC raised its set-point to
0.53 mg/L (0.30-0.40 before) with nothing flowing, which the timeseries then showed as its
injection; under a pipe-329 break 14-18 h boosters 60 and 61 pass no water either. So a booster
whose node passes less than ``IDLE_SHARE`` of the step's median link flow holds the set-point
it last applied, read from the measured link flows, as a utility's flow meters at the booster
station would show it. Units: flows in the network's units (only ratios are used); set-points
mg/L.
"""

from __future__ import annotations

import numpy as np

IDLE_SHARE = 1e-3        # throughflow below this share of the median link flow: no water


class IdleHold:
    """Per booster (scenario order) the links at its node; :meth:`apply` holds the boosters
    whose node passes no water at their last applied value. ``held_steps`` counts per booster
    the control steps it was held (kpis.json ``solver.idle_booster_steps``)."""

    def __init__(self, link_nodes: np.ndarray, booster_nodes: np.ndarray, booster_ids: list[str]):
        ln = np.asarray(link_nodes, dtype=np.int64)
        self.links = [np.nonzero((ln[:, 0] == b) | (ln[:, 1] == b))[0] for b in booster_nodes]
        self.ids = list(booster_ids)
        self.held_steps: dict[str, int] = {}

    @classmethod
    def of(cls, network, booster_ids: list[str]) -> "IdleHold":
        return cls(network.link_nodes, np.array([network.node_index(b) for b in booster_ids],
                                                dtype=np.int64), booster_ids)

    def flowing_share(self, flows: np.ndarray) -> np.ndarray:
        """(B,) share of the rows of ``flows`` (T, links; e.g. a state's predicted hydraulics)
        at which each booster's node passes water."""
        f = np.asarray(flows, dtype=float)
        if f.ndim != 2 or not f.shape[0]:
            return np.ones(len(self.links))
        return 1.0 - np.mean([self.idle(q) for q in f], axis=0)

    def idle(self, flow: np.ndarray | None) -> np.ndarray:
        """(B,) bool: the booster's node passes no water at these link flows (NaN or missing
        flows: not idle, nothing is known)."""
        out = np.zeros(len(self.links), dtype=bool)
        if flow is None:
            return out
        q = np.abs(np.asarray(flow, dtype=float))
        moving = q[np.isfinite(q) & (q > 0)]
        if moving.size == 0:
            return out
        floor = IDLE_SHARE * float(np.median(moving))
        for k, li in enumerate(self.links):
            ql = q[li]
            out[k] = li.size > 0 and bool(np.all(np.isfinite(ql))) and float(ql.sum()) < floor
        return out

    def step(self, k0: int, u: np.ndarray, measurements, stats: dict) -> np.ndarray:
        """A controller's output ``u`` (scenario order) at step ``k0`` with the idle boosters
        at what they applied (``measurements.injection``), counted in ``stats``."""
        if k0 <= 0:
            return u
        u = self.apply(u, measurements.injection, getattr(measurements, "flow", None))
        stats["idle_booster_steps"] = dict(self.held_steps)
        return u

    def apply(self, u: np.ndarray, last: np.ndarray, flow: np.ndarray | None) -> np.ndarray:
        """``u`` (B,) with the idle boosters at ``last`` (B,), the values they applied."""
        mask = self.idle(flow)
        if not mask.any():
            return u
        u = np.array(u, dtype=float, copy=True)
        u[mask] = np.asarray(last, dtype=float)[mask]
        for k in np.nonzero(mask)[0]:
            self.held_steps[self.ids[k]] = self.held_steps.get(self.ids[k], 0) + 1
        return u
