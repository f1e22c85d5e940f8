"""Synthetic :class:`~dwqc_cli.identify.model.StateModel` objects with the structure of an
identified chlorine model (time-varying transport delays, mixing over a few delays, decay
gains < 1, a free response, SETPOINT inflow terms), for unit tests and benchmarks of the
controllers independent of the identification stage. Not a model of any real network."""

from __future__ import annotations

import numpy as np

from dwqc_cli.identify.model import StateModel, Terms


def synthetic_model(n_nodes: int = 4, n_boosters: int = 3, n_steps: int = 900, seed: int = 0,
                    links: list[tuple[int, int]] | None = None, spread: int = 3,
                    max_delay: int = 30, uncertainty: float = 0.05, state: str = "normal",
                    series: list[tuple[int, int]] | None = None, free_level: float = 0.02
                    ) -> StateModel:
    """A model where booster b reaches node n (for (n, b) in ``links``; default every booster
    reaches every node, the nearest strongly) through a delay that varies over the day and is
    smeared over ``spread`` consecutive delays. ``series`` (up, down) pairs give the down
    booster an inflow model ``inflow_down(k) = 0.9 u_up(k - delay) + small free part``.
    Parameter boxes are nominal * (1 -/+ uncertainty)."""
    rng = np.random.default_rng(seed)
    if links is None:
        links = [(n, b) for n in range(n_nodes) for b in range(n_boosters)]
    k = np.arange(n_steps)
    K, R, Bb, Dd, V = [], [], [], [], []
    for (n, b) in links:
        strong = (n % n_boosters) == b
        gain = rng.uniform(0.7, 0.95) if strong else rng.uniform(0.0, 0.25)
        if gain < 0.02:
            continue
        base = rng.integers(2, max_delay)
        amp = rng.uniform(0.0, 0.3) * base
        phase = rng.uniform(0, 2 * np.pi)
        delay = np.maximum(1, np.round(base + amp * np.sin(2 * np.pi * k / 288 + phase))).astype(int)
        w = np.ones(spread) / spread
        for s in range(spread):
            K.append(k)
            R.append(np.full(n_steps, n))
            Bb.append(np.full(n_steps, b))
            Dd.append(delay + s)
            V.append(np.full(n_steps, gain * w[s]) * (1 + 0.05 * np.sin(2 * np.pi * k / 288 + s)))
    kk, rr, bb, dd, vv = (np.concatenate(a) for a in (K, R, Bb, Dd, V))
    ok = kk - dd >= 0
    terms = Terms(kk[ok], rr[ok], bb[ok], dd[ok], vv[ok], vv[ok] * (1 - uncertainty),
                  vv[ok] * (1 + uncertainty))
    free = free_level * (1 + 0.3 * np.sin(2 * np.pi * k[:, None] / 288 + np.arange(n_nodes)[None, :]))
    iK, iR, iB, iD, iV = [], [], [], [], []
    inflow_free = np.zeros((n_steps, n_boosters))
    for (up, down) in (series or []):
        dl = 6
        iK.append(k[dl:]); iR.append(np.full(n_steps - dl, down)); iB.append(np.full(n_steps - dl, up))
        iD.append(np.full(n_steps - dl, dl)); iV.append(np.full(n_steps - dl, 0.9))
        inflow_free[:, down] = 0.01
    if iK:
        ik, ir, ib, idd, iv = (np.concatenate(a) for a in (iK, iR, iB, iD, iV))
        inflow = Terms(ik, ir, ib, idd, iv, iv * (1 - uncertainty), iv * (1 + uncertainty))
    else:
        inflow = Terms.empty()
    return StateModel(state=state, boosters=tuple(f"b{i}" for i in range(n_boosters)),
                      booster_types=tuple("SETPOINT" for _ in range(n_boosters)),
                      nodes=tuple(f"n{i}" for i in range(n_nodes)), control_step_s=300.0,
                      n_steps=n_steps, terms=terms, free=free, free_lo=free * (1 - uncertainty),
                      free_hi=free * (1 + uncertainty), inflow_terms=inflow,
                      inflow_free=inflow_free if iK else None,
                      metadata={"synthetic": True, "seed": seed})
