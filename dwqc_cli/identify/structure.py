"""Model structure: per output row and time the delay sets I(k) and prior coefficients.

A :class:`Structure` lists candidate terms (k, row, b, d, prior) — "output ``row`` at control step
k may depend on booster b's outlet over step k - d, with about ``prior`` weight" — for two kinds
of rows: monitored nodes (``rows``) and SETPOINT-booster inflows (``inflow``).

Source of the structure, in order of preference:

1. the partition stage's forward-tracking path kernel (``dwqc_cli.partition``), when available;
2. :func:`tracking_structure` — the FALLBACK built here: a vectorised forward tracking of unit
   parcels released at every booster in the middle of every control step through the predicted
   hydraulics of the operational state (EPANET hydraulics with the state's faults held on). At
   each junction a parcel splits in proportion to the outflows (demand withdraws its share);
   tanks and reservoirs absorb it; an *active SETPOINT booster* absorbs it too (its outlet is its
   own setpoint), and the arrival is recorded as a term of that booster's inflow. The prior is
   the carried flow fraction times bulk decay only (wall decay is left to the estimation).

Arrival at t_a (s) of the parcel released in step j gives terms at k = floor(t_a/dt) and
floor(t_a/dt) + 1, i.e. delays d = k - j: every sample within one step of the arrival — this
covers the half-step uncertainty of the mid-step release and EPANET's segment tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dwqc_cli.plant import HydraulicRecord, Network


@dataclass(frozen=True, eq=False)
class Structure:
    """Candidate terms. ``kind`` 0: monitored-node row; 1: booster-inflow row (row = booster)."""

    k: np.ndarray
    row: np.ndarray
    b: np.ndarray
    d: np.ndarray
    prior: np.ndarray
    kind: np.ndarray
    source: str = "tracking"

    def select(self, kind: int) -> "Structure":
        m = self.kind == kind
        return Structure(self.k[m], self.row[m], self.b[m], self.d[m], self.prior[m],
                         self.kind[m], self.source)


def _link_displacement(hyd: HydraulicRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed cumulative displacement X (T+1, L) at hydraulic-step boundaries and its running
    maxima forward (X) and backward (-X), for first-passage times of parcels in either direction."""
    v = np.abs(hyd.velocity) * np.sign(hyd.flow) * (hyd.status > 0)
    X = np.vstack([np.zeros(v.shape[1]), np.cumsum(v * hyd.durations[:, None], axis=0)])
    return X, np.maximum.accumulate(X, axis=0), np.maximum.accumulate(-X, axis=0)


def tracking_structure(net: Network, hyd: HydraulicRecord, *, booster_nodes: list[int],
                       setpoint: np.ndarray, monitored_nodes: list[int], control_step_s: float,
                       n_steps: int, min_weight: float = 2e-3, max_hops: int = 60) -> Structure:
    """Forward tracking (FALLBACK when the partition kernel is unavailable; see module doc).

    ``booster_nodes``/``monitored_nodes`` are 0-based node indices; ``setpoint`` marks SETPOINT
    boosters (which absorb parcels). ``n_steps`` control steps of ``control_step_s`` s.
    Long because it is one Lagrangian tracking loop (parcel state shared across the steps);
    it is the fallback route, the kernel route is the one in use."""
    dt = float(control_step_s)
    T = len(hyd.times)
    bounds = np.append(hyd.times, hyd.times[-1] + hyd.durations[-1])
    X, Pf, Pb = _link_displacement(hyd)
    L = net.length.copy()
    L[np.array([t != "pipe" for t in net.link_types])] = 0.0  # pumps/valves: no transit time
    kb = net.kbulk / 86400.0  # 1/s (negative)
    a, bnd = net.link_nodes[:, 0], net.link_nodes[:, 1]
    n_nodes = net.n_nodes
    node_type = np.array(net.node_types)
    sink = (node_type != "junction")
    mon_pos = np.full(n_nodes, -1)
    mon_pos[np.asarray(monitored_nodes, dtype=int)] = np.arange(len(monitored_nodes))
    bpos = np.full(n_nodes, -1)
    bpos[np.asarray(booster_nodes, dtype=int)] = np.arange(len(booster_nodes))
    absorbs = np.zeros(n_nodes, bool)
    absorbs[np.asarray(booster_nodes, dtype=int)[np.asarray(setpoint, bool)]] = True

    # outflow fractions per (hydraulic step, link) from the upstream node's total outflow
    q = hyd.flow * (hyd.status > 0)
    up = np.where(q >= 0, a, bnd)            # (T, L) upstream node of each link
    dn = np.where(q >= 0, bnd, a)
    aq = np.abs(q)
    out_tot = np.zeros((T, n_nodes))
    np.add.at(out_tot, (np.repeat(np.arange(T), q.shape[1]), up.ravel()), aq.ravel())
    out_tot += np.maximum(hyd.demand, 0.0) * (node_type == "junction")
    frac = np.where(aq > 1e-9, aq / np.maximum(out_tot[np.arange(T)[:, None], up], 1e-12), 0.0)
    # share of each link in its downstream node's inflow: the concentration impact factor
    in_tot = np.zeros((T, n_nodes))
    np.add.at(in_tot, (np.repeat(np.arange(T), q.shape[1]), dn.ravel()), aq.ravel())
    in_tot += np.maximum(-hyd.demand, 0.0) * (node_type == "junction")
    share = np.where(aq > 1e-9, aq / np.maximum(in_tot[np.arange(T)[:, None], dn], 1e-12), 0.0)
    # per (step, node): outgoing links padded to max degree
    deg = max(int(np.bincount(np.r_[a, bnd]).max()), 1)
    out_links = np.full((T, n_nodes, deg), -1, dtype=np.int64)
    fill = np.zeros((T, n_nodes), dtype=np.int64)
    for j in range(q.shape[1]):
        ok = frac[:, j] > 0
        tt = np.nonzero(ok)[0]
        nn = up[tt, j]
        out_links[tt, nn, fill[tt, nn]] = j
        fill[tt, nn] += 1

    recs: list[tuple[np.ndarray, ...]] = []
    B = len(booster_nodes)
    jj = np.arange(n_steps)
    for bi, node in enumerate(booster_nodes):
        # parcels: node, time, weight, decay, injection step
        p_node = np.full(n_steps, node, dtype=np.int64)
        p_t = (jj + 0.5) * dt
        p_w = np.ones(n_steps)
        p_j = jj.copy()
        for _hop in range(max_hops):
            if p_node.size == 0:
                break
            h = np.clip(np.searchsorted(bounds, p_t, side="right") - 1, 0, T - 1)
            links = out_links[h, p_node]                      # (P, deg)
            valid = links >= 0
            pi, ci = np.nonzero(valid)
            lk = links[pi, ci]
            w = p_w[pi].copy()
            mass = p_w[pi] * frac[h[pi], lk]  # parcel mass share, for pruning only
            t0 = p_t[pi]
            fwd = q[h[pi], lk] >= 0
            # first passage: displacement at entry, then the step where the running max reaches
            hh = h[pi]
            x0 = X[hh, lk] + (X[hh + 1, lk] - X[hh, lk]) * np.clip(
                (t0 - bounds[hh]) / np.maximum(hyd.durations[hh], 1e-9), 0, 1)
            target = np.where(fwd, x0 + L[lk], -x0 + L[lk])
            t1 = np.full(lk.size, np.inf)
            for link in np.unique(lk):
                m = lk == link
                col = np.where(fwd[m], 0, 1)
                for c, P in ((0, Pf[:, link]), (1, Pb[:, link])):
                    mm = col == c
                    if not mm.any():
                        continue
                    idx = np.nonzero(m)[0][mm]
                    s = np.searchsorted(P, target[idx], side="left")  # boundary index reached
                    s = np.maximum(s, hh[idx] + 1)
                    okk = s <= T
                    sb = np.clip(s - 1, 0, T - 1)
                    xs = X[sb, link] if c == 0 else -X[sb, link]
                    xe = X[np.clip(s, 0, T), link] if c == 0 else -X[np.clip(s, 0, T), link]
                    span = np.maximum(xe - xs, 1e-12)
                    fr = np.clip((target[idx] - xs) / span, 0, 1)
                    tt = bounds[sb] + fr * hyd.durations[sb]
                    tt = np.maximum(tt, t0[idx])
                    t1[idx] = np.where(okk, tt, np.inf)
            fin = np.isfinite(t1)
            tarr = np.where(fin, t1, 0.0)
            ha = np.clip(np.searchsorted(bounds, tarr, side="right") - 1, 0, T - 1)
            nxt = dn[hh, lk]
            w = w * np.exp(kb[lk] * np.maximum(tarr - t0, 0)) * share[ha, lk]
            keep = fin & (t1 < n_steps * dt) & (w >= min_weight) & (mass >= min_weight * 1e-2)
            nxt, t1, w, jpar = nxt[keep], t1[keep], w[keep], p_j[pi][keep]
            # record arrivals at monitored nodes and at SETPOINT boosters (inflow rows)
            mp = mon_pos[nxt]
            hit = mp >= 0
            if hit.any():
                recs.append((np.zeros(hit.sum(), np.int64), mp[hit], np.full(hit.sum(), bi),
                             jpar[hit], t1[hit], w[hit]))
            bp = bpos[nxt]
            hitb = (bp >= 0) & absorbs[nxt]
            if hitb.any():
                recs.append((np.ones(hitb.sum(), np.int64), bp[hitb], np.full(hitb.sum(), bi),
                             jpar[hitb], t1[hitb], w[hitb]))
            go = ~(sink[nxt] | absorbs[nxt])
            p_node, p_t, p_w, p_j = nxt[go], t1[go], w[go], jpar[go]
    if not recs:
        z = np.zeros(0, np.int64)
        return Structure(z, z, z, z, np.zeros(0), z)
    kind, row, b, j, ta, w = (np.concatenate(c) for c in zip(*recs))
    k0 = np.floor(ta / dt).astype(np.int64)
    ks = np.r_[k0, k0 + 1]
    kind, row, b, j, w = (np.r_[x, x] for x in (kind, row, b, j, w))
    w = w * 0.5
    d = ks - j
    ok = (ks >= 1) & (ks < n_steps) & (d >= 0)
    kind, row, b, d, ks, w = kind[ok], row[ok], b[ok], d[ok], ks[ok], w[ok]
    # merge duplicates (several paths with the same delay), deterministic order
    key = np.stack([kind, row, ks, b, d], axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    prior = np.zeros(len(uniq))
    np.add.at(prior, inv.ravel(), w)
    return Structure(k=uniq[:, 2], row=uniq[:, 1], b=uniq[:, 3], d=uniq[:, 4], prior=prior,
                     kind=uniq[:, 0], source="tracking (fallback, dwqc_cli.identify.structure)")
