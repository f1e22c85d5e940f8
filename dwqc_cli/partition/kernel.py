"""Forward-tracking path analysis (thesis Algorithm 3.0, Figs 3.4-3.5) as a sparse dynamic
programme on the tracking grid.

Chlorine injected at booster b during control step k is tracked forward along the predicted
flows: through each link with its Lagrangian transit time and first-order bulk + wall decay
(:mod:`.transport`), mixed at junctions in proportion to the inflows, mixed completely in tanks
(a draining tank is a source of what it holds), and stopped at every *active SETPOINT* source
downstream (a SETPOINT booster resets the concentration it sends on, so it masks the boosters
upstream of it; so do the .inp's own SETPOINT sources that are not boosters). FLOWPACED and MASS
boosters add to what arrives. Water that leaves through demands or into reservoirs is gone.

Instead of enumerating paths (which explodes on loops), the node concentrations at every tracking
time t_j = j*tau are kept as sparse linear functionals of the booster inputs u_b(k): a row of
G_j (nodes x (booster, step) columns) says how much of u_b(k) is in the node's mixed inflow at
t_j. G_j is a sparse combination of earlier rows (exact link transit, linear interpolation
between tracking times) plus the exact booster emissions; links shorter than tau are resolved on
the same level by a nilpotent iteration (flow is acyclic at an instant). Each level is a few sparse
products on CSR arrays (:mod:`.sparse_dp`), reading a store that keeps only the rows later levels
still read. Only what the sampled rows (the targets and the boosters' inlets) depend on is
computed: transit times only on the links whose water can reach one of them at some time
(:func:`~.tracking.upstream_links`), and, backwards over the levels, only the rows a sampled row
reads (:func:`needed_rows`): a generated ky4 scenario propagates 9 % of its rows. Both leave
every sampled coefficient as it was, bit for bit.

The result is the time-varying kernel of thesis eq. 3.25-3.27 in COO form:
``y_n(m) = sum_b sum_d coef * u_b(m - d) + free_n(m)`` with entries (b, n, k = m - d, d, coef),
d >= 1 control steps. u_b(k) is what booster b applies over [k*dt, (k+1)*dt).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from dwqc_cli.config.models import Booster, Quality
from dwqc_cli.hydraulics import OperationalState
from dwqc_cli.partition.sparse_dp import Store, level_csr, matmat, plus, pruned
from dwqc_cli.partition.tracking import (interpolated_edges, tracking_setup)
from dwqc_cli.partition.transport import (LITRES_PER_VOLUME, Transport, flow_factor)
from dwqc_cli.plant import Network

DEFAULT_PRUNE = 1e-6
DENSE_MAX_CANDIDATES = 1 << 30    # dense (batched) route for any count; sparse kept for reference


@dataclass(frozen=True, eq=False)
class KernelTerms:
    """COO kernel entries: ``coef[e]`` multiplies u[b[e]](inj_step[e]) in output ``row[e]`` at
    control step ``out_step[e] = inj_step[e] + d[e]`` (delay d >= 1 control steps). (The
    identified models' :class:`~dwqc_cli.identify.model.Terms` index by output step ``k``.)"""

    b: np.ndarray
    row: np.ndarray
    inj_step: np.ndarray
    d: np.ndarray
    coef: np.ndarray

    @staticmethod
    def empty() -> "KernelTerms":
        z = np.zeros(0, dtype=np.int64)
        return KernelTerms(z, z, z, z, np.zeros(0))

    def __len__(self) -> int:
        return int(self.b.size)

    @property
    def out_step(self) -> np.ndarray:
        return self.inj_step + self.d

    def select(self, mask: np.ndarray) -> "KernelTerms":
        return KernelTerms(self.b[mask], self.row[mask], self.inj_step[mask], self.d[mask],
                           self.coef[mask])

    def gains(self, n_b: int, n_rows: int, n_steps: int) -> np.ndarray:
        """(n_b, n_rows, n_steps + 1): sum of coefficients reaching each output step m — the
        share of the node's chlorine at t_m a constant unit injection from b would give."""
        g = np.zeros((n_b, n_rows, n_steps + 1))
        m = np.minimum(self.out_step, n_steps)
        np.add.at(g, (self.b, self.row, m), self.coef)
        return g


@dataclass(frozen=True, eq=False)
class PathKernel:
    """Path-analysis kernel of one operational state (see module docstring).

    ``terms`` rows index ``targets``; ``inflow`` rows index ``boosters`` and give each booster
    node's mixed inflow (before its own source) — for a SETPOINT booster that is the value it
    must stay above to remain active (outlet = max(setpoint, inflow))."""

    state: str
    boosters: tuple[str, ...]
    booster_types: tuple[str, ...]
    targets: tuple[str, ...]
    control_step_s: float
    n_steps: int
    tau_s: float
    terms: KernelTerms
    inflow: KernelTerms
    disconnected: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    meta: dict = field(default_factory=dict)

    def _bn(self, booster: str | int, target: str | int) -> tuple[int, int]:
        b = booster if isinstance(booster, int) else self.boosters.index(str(booster))
        n = target if isinstance(target, int) else self.targets.index(str(target))
        return b, n

    def pair(self, booster: str | int, target: str | int) -> KernelTerms:
        """Entries of one (booster, target) pair."""
        b, n = self._bn(booster, target)
        return self.terms.select((self.terms.b == b) & (self.terms.row == n))

    def gain(self, booster: str | int, target: str | int) -> np.ndarray:
        """(n_steps + 1,) share of target's chlorine at each control time t_m coming from a
        constant unit injection at ``booster`` (decay included)."""
        t = self.pair(booster, target)
        g = np.zeros(self.n_steps + 1)
        np.add.at(g, np.minimum(t.out_step, self.n_steps), t.coef)
        return g

    def gain_matrix(self) -> np.ndarray:
        """(B, n_targets, n_steps + 1) of :meth:`gain` for every pair."""
        return self.terms.gains(len(self.boosters), len(self.targets), self.n_steps)

    def impact(self, booster: str | int, target: str | int) -> np.ndarray:
        """(n_steps,) total impact of u_b(k) on target, summed over delays, per injection k."""
        t = self.pair(booster, target)
        out = np.zeros(self.n_steps)
        np.add.at(out, t.inj_step, t.coef)
        return out

    def delay_set(self, booster: str | int, target: str | int, *, min_coef: float = 1e-3,
                  steps: tuple[int, int] | None = None) -> tuple[int, int] | None:
        """(n_min, n_max) control-step delays with a coefficient >= ``min_coef`` (thesis eq.
        3.23: I = {n_min, ..., n_max}), over injection steps in ``steps`` [k0, k1); None when
        the booster never reaches the target."""
        t = self.pair(booster, target)
        m = t.coef >= min_coef
        if steps is not None:
            m &= (t.inj_step >= steps[0]) & (t.inj_step < steps[1])
        if not m.any():
            return None
        return int(t.d[m].min()), int(t.d[m].max())


@dataclass
class _Edges:
    j: np.ndarray
    lev: np.ndarray
    node: np.ndarray
    tgt: np.ndarray
    w: np.ndarray

    def src_key(self, n_nodes: int) -> np.ndarray:
        """Sort key (level, target, source node)."""
        return (self.j * n_nodes + self.tgt) * n_nodes + self.node

    def select(self, mask: np.ndarray) -> "_Edges":
        return _Edges(self.j[mask], self.lev[mask], self.node[mask], self.tgt[mask],
                      self.w[mask])


def needed_rows(past: _Edges, same: _Edges, n_lev: int, n_nodes: int, rows: np.ndarray,
                sample_every: int) -> np.ndarray:
    """Which (level, node) rows of G the sampled ``rows`` depend on.

    Parameters
    ----------
    past, same : _Edges
        The DP's past-level and same-level edges (target (j, tgt) reads source (lev, node)).
    n_lev, n_nodes : int
        Tracking levels after level 0; network nodes.
    rows : np.ndarray
        Node indices whose rows are sampled at every level j with ``j % sample_every == 0``.
    sample_every : int
        Tracking levels per control step.

    Returns
    -------
    np.ndarray
        ((n_lev + 1), n_nodes) bool: a row is needed when it is sampled or a needed row reads
        it (backwards over the levels; the same-level edges closed within each level). Edges
        into rows not needed can be dropped before the DP: every needed row keeps its value
        exactly, entry for entry (water tracked to nodes that lead to no sampled row).
    """
    need = np.zeros((n_lev + 1, n_nodes), dtype=bool)
    need[sample_every::sample_every, rows] = True
    po, pb = _by_level(past.j, n_lev)
    so, sb = _by_level(same.j, n_lev)
    for j in range(n_lev, 0, -1):
        s = so[sb[j]:sb[j + 1]]
        if s.size:
            tgt, src = same.tgt[s], same.node[s]
            while True:     # close: a needed row's same-level sources are needed
                add = need[j, tgt] & ~need[j, src]
                if not add.any():
                    break
                need[j, src[add]] = True
        p = po[pb[j]:pb[j + 1]]
        hit = p[need[j, past.tgt[p]]]
        need[past.lev[hit], past.node[hit]] = True
    return need


def _edges(network: Network, tr: Transport, boosters: tuple[str, ...], btypes: tuple[str, ...],
           masked: set[str], tank_kb: dict[str, float], col_of, dt: float):
    """Vectorised edge lists of the DP: past-level (interpolated), same-level, emissions (long
    because the three edge kinds share the per-link arrays computed at its top)."""
    n_nodes = network.n_nodes
    tau = tr.tau_s
    n_lev = tr.times.size - 1
    ntype = np.array(network.node_types)
    is_tank = ntype == "tank"
    is_res = ntype == "reservoir"
    qa = np.abs(tr.flow)
    flowing = tr.exit >= 0
    jj = np.broadcast_to(np.arange(n_lev + 1)[:, None], tr.exit.shape)
    # total inflow per (level, node) (including water that was already in the link at t=0)
    size = (n_lev + 1) * n_nodes      # bincount: np.add.at's sums, in the same order, faster
    sumin = np.bincount(jj[flowing] * n_nodes + tr.exit[flowing], weights=qa[flowing],
                        minlength=size).reshape(n_lev + 1, n_nodes)
    supply = np.where((ntype == "junction")[None, :] & (tr.demand < 0), -tr.demand, 0.0)
    denom = sumin + supply
    # tanks: completely mixed, c_j = (c_{j-1} V_{j-1} e^{-k tau} + tau sum Qin c_in)/(V_{j-1} + tau Qin)
    ff = flow_factor(network)
    v_prev = np.vstack([tr.tank_volume[:1], tr.tank_volume[:-1]])
    tank_den = np.where(is_tank[None, :], np.nan_to_num(v_prev) + tau * sumin * ff, 1.0)
    # outflow per (level, node), for MASS boosters (L/min)
    start, end = network.link_nodes[:, 0], network.link_nodes[:, 1]
    upstream = np.where(tr.flow > 0, start[None, :], np.where(tr.flow < 0, end[None, :], -1))
    up_ok = upstream >= 0
    sumout = np.bincount(jj[up_ok] * n_nodes + upstream[up_ok], weights=qa[up_ok],
                         minlength=size).reshape(n_lev + 1, n_nodes)

    valid = flowing & (tr.src >= 0) & ~is_res[np.maximum(tr.exit, 0)]
    j_e = jj[valid]
    e = tr.exit[valid]
    s_node = tr.src[valid]
    s_t = tr.entry_s[valid]
    q_e = qa[valid]
    tank_e = is_tank[e]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(tank_e, tau * q_e * ff / tank_den[j_e, e], q_e / denom[j_e, e])
    w = np.nan_to_num(w) * tr.survive[valid]

    bidx = {network.node_index(b): k for k, b in enumerate(boosters)}
    role = np.zeros(n_nodes, dtype=np.int8)     # 0 plain, 1 SETPOINT booster, 2 FLOWPACED, 3 MASS, 4 masked
    bpos = np.full(n_nodes, -1, dtype=np.int64)
    for i, k in bidx.items():
        role[i] = {"SETPOINT": 1, "FLOWPACED": 2, "MASS": 3}.get(btypes[k], 1)
        bpos[i] = k
    for m in masked:
        if network.has_node(m):
            role[network.node_index(m)] = 4
    r = role[s_node]
    # emissions: exact injection step of the entry time (u(k) acts over (t_k, t_k+1])
    em = (r == 1) | (r == 2) | (r == 3)
    k_em = np.ceil(s_t[em] / dt - 1e-9).astype(np.int64) - 1
    w_em = w[em].copy()
    if (r == 3).any():
        mass = r[em] == 3
        lev_s = np.clip(np.round(s_t[em][mass] / tau).astype(np.int64), 0, n_lev)
        q_out = sumout[lev_s, s_node[em][mass]] * ff * LITRES_PER_VOLUME[network.si] * 60.0
        w_em[mass] = np.where(q_out > 0, w_em[mass] / np.maximum(q_out, 1e-300), 0.0)
    # a sample at t_j is the mean of what arrived over (t_j - tau, t_j] (as EPANET reports the
    # mix of its last quality step): split the emission between the step holding s and the one
    # before by the part of (s - tau, s] in each
    s_em = s_t[em]
    t_k = (k_em + 0) * dt
    frac_in = np.clip((s_em - t_k) / tau, 0.0, 1.0)
    bb = bpos[s_node[em]]
    je, ee = j_e[em], e[em]
    emis = (np.concatenate([je, je]), np.concatenate([ee, ee]),
            np.concatenate([col_of(bb, np.maximum(k_em, 0)), col_of(bb, np.maximum(k_em - 1, 0))]),
            np.concatenate([w_em * frac_in, w_em * (1 - frac_in)]))
    keep_e = emis[3] > 0
    emis = tuple(x[keep_e] for x in emis)
    # interpolated edges from what the source node held (plain nodes, tanks, FLOWPACED/MASS inflow)
    lev, wt, jt, nd, tg = interpolated_edges(r, s_t, tau, j_e, w, s_node, e)
    # tank self terms (what stays in the tank from the previous level)
    t_idx = np.nonzero(is_tank & (role != 4) & (role != 1))[0]
    if t_idx.size:
        lam = np.array([-tank_kb.get(network.node_ids[i], 0.0) / 86400.0 for i in t_idx])
        levels = np.arange(1, n_lev + 1)
        vp = np.nan_to_num(v_prev[1:, t_idx])
        alpha = vp * np.exp(-np.maximum(lam, 0.0) * tau)[None, :] / tank_den[1:, t_idx]
        lj = np.repeat(levels, t_idx.size)
        lt = np.tile(t_idx, levels.size)
        la = np.nan_to_num(alpha.ravel())
        ok = la > 0
        lev = np.concatenate([lev, lj[ok] - 1])
        wt = np.concatenate([wt, la[ok]])
        jt = np.concatenate([jt, lj[ok]])
        nd = np.concatenate([nd, lt[ok]])
        tg = np.concatenate([tg, lt[ok]])
    same = lev >= jt
    past = _Edges(jt[~same], lev[~same], nd[~same], tg[~same], wt[~same])
    samel = _Edges(jt[same], lev[same], nd[same], tg[same], wt[same])
    return past, samel, emis


def _by_level(j: np.ndarray, n_lev: int) -> tuple[np.ndarray, np.ndarray]:
    o = np.argsort(j, kind="stable")
    bounds = np.searchsorted(j[o], np.arange(n_lev + 2))
    return o, bounds


def _closed(g: tuple, a: tuple, n_nodes: int, n_cols: int, prune: float) -> tuple:
    """(I + A + A^2 + ...) g for one level's same-level edges ``a`` (n_nodes x n_nodes CSR,
    acyclic but for self-loops of weight below 1) and that level's rows ``g`` (CSR, n_nodes
    x n_cols), by repeated squaring on the part that moves: y = A g, then y <- (I + P) y,
    P <- P^2 from P = A, which holds the powers 1 .. 2^r after r rounds (rows only where
    same-level edges arrive); g + y at the end. Chains of zero-delay links 50 deep
    (Micropolis) take 6 rounds where the series took 50 products. Entries below ``prune``
    are dropped from every product (a power's entry below it moves a coefficient of at most
    1 by less)."""
    y = pruned(matmat(n_nodes, n_cols, a, g), prune)
    if y[0][-1] == 0:
        return g
    p = a
    for _ in range(8):      # powers up to 2^8: past the 200 terms the series ran to
        py = pruned(matmat(n_nodes, n_cols, p, y), prune)
        if py[0][-1] == 0:
            break
        y = pruned(plus(y, py, n_nodes, n_cols), prune)
        p = pruned(matmat(n_nodes, n_nodes, p, p), prune)
        if p[0][-1] == 0:
            break
    return pruned(plus(g, y, n_nodes, n_cols), prune)


def propagate(network: Network, tr: Transport, boosters: tuple[str, ...],
              btypes: tuple[str, ...], masked: set[str], tank_kb: dict[str, float], *,
              n_cols: int, col_of, dt: float, sample_every: int, rows: np.ndarray,
              prune: float = DEFAULT_PRUNE) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Run the DP; return, for each control time t_m (m = 1..), the entries (row index into
    ``rows``, column, value) of G at that time.

    Level j is sparse products on CSR arrays: G_j = [P_j E_j] [H; I] (P_j: the past edges
    arriving at level j, reading the stored rows H of earlier levels; E_j: the emissions,
    reading unit rows), entries below ``prune`` dropped; then the same-level edges A_j
    applied until nothing is left (X <- A_j X, pruned; G_j = G_j + X + ..., pruned). Each
    coefficient is summed in the order of the edges, as the DP is written."""
    n_nodes = network.n_nodes
    n_lev = tr.times.size - 1
    past, same, emis = _edges(network, tr, boosters, btypes, masked, tank_kb, col_of, dt)
    need = needed_rows(past, same, n_lev, n_nodes, rows, sample_every)
    past, same = past.select(need[past.j, past.tgt]), same.select(need[same.j, same.tgt])
    keep = need[emis[0], emis[1]]
    emis = tuple(x[keep] for x in emis)
    ref = n_cols + past.lev * n_nodes + past.node
    last_use = np.full((n_lev + 1) * n_nodes, -1, dtype=np.int64)
    np.maximum.at(last_use, ref - n_cols, past.j)
    # past edges first, then emissions, each in its own order, within a (level, target) row
    past_lv = level_csr(np.concatenate([past.j, emis[0]]), np.concatenate([past.tgt, emis[1]]),
                         np.concatenate([ref, emis[2].astype(np.int64)]),
                         np.concatenate([past.w, emis[3]]), n_nodes=n_nodes)
    o = np.argsort(same.src_key(n_nodes), kind="stable")     # within a row: by source node
    same_lv = level_csr(same.j[o], same.tgt[o], same.node[o], same.w[o], n_nodes=n_nodes)
    store = Store(n_lev, n_nodes, n_cols, last_use)
    out = []
    pos = np.arange(rows.size)
    for j in range(1, n_lev + 1):
        g = pruned(matmat(n_nodes, n_cols, past_lv(j), store.csr()), prune)
        a = same_lv(j)
        if a[0][-1] and g[0][-1]:
            g = _closed(g, a[:3], n_nodes, n_cols, prune)
        if j % sample_every == 0:
            ln = np.diff(g[0])[rows]
            idx = np.repeat(g[0][rows] - (np.cumsum(ln) - ln), ln) + np.arange(int(ln.sum()))
            out.append((np.repeat(pos, ln), g[1][idx], g[2][idx]))
        store.append(j, g)
    return out



def path_kernel(network: Network, state: OperationalState, boosters: Sequence[str | Booster],
                targets: Sequence[str], control_step_s: float | None = None,
                n_steps: int | None = None, *, tau_s: float | None = None,
                booster_types: Sequence[str] | None = None, quality: Quality | None = None,
                prune: float = DEFAULT_PRUNE) -> PathKernel:
    """Forward-tracking path kernel of ``state`` (see module docstring).

    ``boosters``: ids (types from ``booster_types``, default SETPOINT) or scenario Booster
    models. ``targets``: node ids (monitored nodes). ``n_steps`` control steps of
    ``control_step_s`` s (default: the state's horizon). ``tau_s``: tracking step (default
    dt/5; dt/tau is made an integer; thesis eq. 3.30 asks dt/5 <= tau <= dt/2). Coefficients
    below ``prune`` are dropped as they arise."""
    ts = tracking_setup(network, state, boosters, targets, control_step_s, n_steps, tau_s,
                        booster_types, quality, upstream_only=True)
    dt, n_steps, ids, tps, targets = ts.dt, ts.n_steps, list(ts.ids), list(ts.tps), ts.targets
    tau, ratio, tr, tank_kb, masked = ts.tau, ts.ratio, ts.transport, ts.tank_kb, ts.masked
    n_b = len(ids)

    def col_of(b: np.ndarray, k: np.ndarray) -> np.ndarray:
        return b * n_steps + np.minimum(k, n_steps - 1)

    t_idx = np.array([network.node_index(t) for t in targets], dtype=np.int64)
    b_idx = np.array([network.node_index(b) for b in ids], dtype=np.int64)
    rows = np.concatenate([t_idx, b_idx])
    samples = propagate(network, tr, ids, tps, masked, tank_kb, n_cols=n_b * n_steps,
                        col_of=col_of, dt=dt, sample_every=ratio, rows=rows, prune=prune)
    terms = _collect(samples, 0, len(targets), n_steps)
    inflow = _collect(samples, len(targets), len(ids), n_steps)
    # a target that is itself a booster reports its outlet: u(m-1) for SETPOINT (+ inflow else)
    extra = []
    for n, tid in enumerate(targets):
        if tid in ids:
            b = ids.index(tid)
            if tps[b] == "SETPOINT":
                terms = terms.select(terms.row != n)
            m = np.arange(1, n_steps + 1)
            extra.append(KernelTerms(np.full(m.size, b), np.full(m.size, n), m - 1,
                                     np.ones(m.size, dtype=np.int64), np.ones(m.size)))
    if extra:
        terms = KernelTerms(*(np.concatenate([getattr(terms, a)] + [getattr(x, a) for x in extra])
                              for a in ("b", "row", "inj_step", "d", "coef")))
    disc = tuple(sorted(set(state.disconnected) & (set(targets) | set(ids))))
    return PathKernel(state=state.name, boosters=ids, booster_types=tps, targets=targets,
                      control_step_s=dt, n_steps=n_steps, tau_s=tau, terms=_sorted(terms),
                      inflow=_sorted(inflow), disconnected=disc, warnings=state.warnings,
                      meta={"masked": sorted(masked)})


def _collect(samples, r0: int, n_rows: int, n_steps: int) -> KernelTerms:
    bs, rs, ks, ds, cs = [], [], [], [], []
    for m1, (row, col, val) in enumerate(samples):
        sel = (row >= r0) & (row < r0 + n_rows)
        if not sel.any():
            continue
        m = m1 + 1
        b = col[sel] // n_steps
        k = col[sel] % n_steps
        bs.append(b)
        rs.append(row[sel] - r0)
        ks.append(k)
        ds.append(np.maximum(m - k, 1))
        cs.append(val[sel])
    if not bs:
        return KernelTerms.empty()
    cat = [np.concatenate(x).astype(np.int64) for x in (bs, rs, ks, ds)]
    return KernelTerms(*cat, np.concatenate(cs))


def _sorted(t: KernelTerms) -> KernelTerms:
    if len(t) == 0:
        return t
    o = np.lexsort((t.d, t.inj_step, t.row, t.b))
    return t.select(o)
