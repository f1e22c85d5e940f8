"""Cheap controllability route: per-booster fraction propagation with arrival tracking.

The full path kernel (:mod:`.kernel`) keeps one column per (booster, injection step); on looped
networks every node ends up depending on many of them, so it does not scale to 10,000-node grids.
Controllability needs much less. This module runs the *same* forward-tracking dynamic programme
(same link transport, junction/tank mixing weights, decay, SETPOINT masking, emissions averaged
over the last tracking step) with

* **one column per booster**: G_j[n, b] = share of node n's mixed inflow at t_j that a constant
  unit injection at b supplies (decay included) — by linearity exactly the kernel's gain summed
  over injection steps (no pruning needed);
* **arrival tracking** (water-age style): for each (node, booster) the *latest* and the *earliest*
  injection step whose chlorine is present with weight >= ``min_coef`` and that weight. At a
  mixing node the latest of the incoming significant components wins (weights of ties summed);
  the weight a component carries is the product of the mixing/decay weights along its best path.
  This gives the kernel's delay range d_min = m - k_latest, d_max = m - k_earliest of the entries
  >= ``min_coef`` without storing any per-step column. It is an approximation where many paths
  each below ``min_coef`` add up to a significant coefficient (the kernel sums them; tracking
  sees none) or where the youngest component fades below ``min_coef`` downstream while an older
  one would not (tracking then reports nothing for that path) — rare, and it only ever narrows
  the range. ``tests/test_partition_routes.py`` checks that both routes agree on the benchmark.
* **bounded history**: only the last R levels are kept, R = the longest transit of any link on
  the tracking grid (+2), in a ring buffer; arrays are float32 (gains, weights) and int16 steps.

Memory: R x N x B x 16 bytes (R <= levels). Time: one gather + segment reduction per level over
the flowing links (numpy ``reduceat`` on tracking edges pre-sorted in blocks of levels).

Long because the vectorised dynamic programme (set-up, block propagation, decoding of the
packed keys) shares one array layout that reads best in one place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from dwqc_cli.config.models import Booster, Quality
from dwqc_cli.errors import NetworkError
from dwqc_cli.hydraulics import OperationalState
from dwqc_cli.partition.tracking import interpolated_edges, tracking_setup
from dwqc_cli.partition.transport import LITRES_PER_VOLUME, Transport, flow_factor
from dwqc_cli.plant import Network

DEFAULT_MIN_COEF = 1e-3
GAIN_BATCH = 64          # booster columns per pass of gains-only runs (many candidates)


@dataclass(frozen=True, eq=False)
class Reach:
    """Per-booster gains and arrival tracking of one state at the control times t_m.

    ``gain[b, n, m]``: share of target n's chlorine at t_m from a constant unit injection at b
    (m = 0..n_steps; m = 0 is 0). ``k_latest[b, n, m]`` / ``k_earliest``: latest / earliest
    injection step k (u_b(k) acts over [k dt, (k+1) dt)) with a coefficient >= ``min_coef`` in
    target n's chlorine at t_m (-1 where none); ``w_latest`` / ``w_earliest`` their weights."""

    state: str
    boosters: tuple[str, ...]
    booster_types: tuple[str, ...]
    targets: tuple[str, ...]
    control_step_s: float
    n_steps: int
    tau_s: float
    min_coef: float
    gain: np.ndarray
    k_latest: np.ndarray
    k_earliest: np.ndarray
    w_latest: np.ndarray
    w_earliest: np.ndarray
    disconnected: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    meta: dict = field(default_factory=dict)

    def _bn(self, booster: str | int, target: str | int) -> tuple[int, int]:
        b = booster if isinstance(booster, int) else self.boosters.index(str(booster))
        n = target if isinstance(target, int) else self.targets.index(str(target))
        return b, n

    def gain_matrix(self) -> np.ndarray:
        """(B, n_targets, n_steps + 1), as :meth:`PathKernel.gain_matrix`."""
        return self.gain

    def delays(self) -> tuple[np.ndarray, np.ndarray]:
        """(d_min, d_max) per (b, n, m) in control steps (NaN where nothing significant)."""
        m = np.arange(self.n_steps + 1)[None, None, :]
        dmin = np.where(self.k_latest >= 0, np.maximum(m - self.k_latest, 1), np.nan)
        dmax = np.where(self.k_earliest >= 0, np.maximum(m - self.k_earliest, 1), np.nan)
        return dmin, dmax

    def delay_set(self, booster: str | int, target: str | int, *,
                  steps: tuple[int, int] | None = None) -> tuple[int, int] | None:
        """(n_min, n_max) control-step delays over output steps in ``steps`` [m0, m1) (all
        when None); None when nothing significant arrives."""
        b, n = self._bn(booster, target)
        dmin, dmax = self.delays()
        lo, hi = dmin[b, n], dmax[b, n]
        if steps is not None:
            lo, hi = lo[steps[0]:steps[1]], hi[steps[0]:steps[1]]
        if not np.isfinite(lo).any():
            return None
        return int(np.nanmin(lo)), int(np.nanmax(hi))


# --------------------------------------------------------------------------- block edges

@dataclass
class _Block:
    j0: int
    j1: int
    # past edges sorted by (level, tgt): flat history row, weight; per level CSR row pointers
    p_row: np.ndarray
    p_w: np.ndarray
    p_bounds: np.ndarray        # (levels + 1,) edge offsets per level
    p_ptr: np.ndarray           # (levels, n + 1) CSR indptr of each level
    # tracking edges (w >= thr) per level ordered by (rank among the target's edges, target):
    # rank 0 holds one edge of every target group, in group order; later ranks merge by max
    t_row: np.ndarray
    t_cost: np.ndarray          # (E, 1) log-weight cost of the edge (see _cost)
    t_bounds: np.ndarray
    t_rel: np.ndarray           # group index of each edge within its level
    r_starts: np.ndarray        # first edge of each (level, rank) run
    r_bounds: np.ndarray        # (levels + 1,) offsets into r_starts
    g_bounds: np.ndarray        # (levels + 1,) group offsets per level
    g_tgt: np.ndarray           # node of each group
    # emission summaries per (level, cell): cell = node * B + b
    e_bounds: np.ndarray
    e_cell: np.ndarray
    e_gain: np.ndarray
    k_bounds: np.ndarray        # emission keys (see _key) per (level, key cell)
    k_cell: np.ndarray
    k_key: np.ndarray
    # same-level edges sorted by (level, generation, tgt)
    s_bounds: np.ndarray        # (levels + 1,)
    s_src: np.ndarray
    s_tgt: np.ndarray
    s_w: np.ndarray
    s_cost: np.ndarray
    s_gen: np.ndarray
    # same-level self-loops per (level, node): generation and factor 1 / (1 - w)
    l_bounds: np.ndarray
    l_node: np.ndarray
    l_gen: np.ndarray
    l_fac: np.ndarray
    l_cost: np.ndarray
    sched: list                 # [s_a, s_b, l_a, l_b] per (level, generation), in order
    u_bounds: list              # (levels + 1,) offsets into sched


class _Setup:
    """Per-state constants of the DP (roles, mixing denominators are per level)."""

    def __init__(self, network: Network, tr: Transport, boosters, btypes, masked, tank_kb,
                 dt: float, n_steps: int):
        self.net = network
        self.tr = tr
        self.n_nodes = network.n_nodes
        self.n_b = len(boosters)
        self.dt = dt
        self.n_steps = n_steps
        ntype = np.array(network.node_types)
        self.is_tank = ntype == "tank"
        self.is_res = ntype == "reservoir"
        self.is_junction = ntype == "junction"
        role = np.zeros(self.n_nodes, dtype=np.int8)  # 0 plain, 1 SETPOINT, 2 FLOWPACED, 3 MASS, 4 masked
        bpos = np.full(self.n_nodes, -1, dtype=np.int64)
        for k, b in enumerate(boosters):
            i = network.node_index(b)
            role[i] = {"SETPOINT": 1, "FLOWPACED": 2, "MASS": 3}.get(btypes[k], 1)
            bpos[i] = k
        for m in masked:
            if network.has_node(m):
                role[network.node_index(m)] = 4
        self.role = role
        self.bpos = bpos
        self.ff = flow_factor(network)
        self.start = network.link_nodes[:, 0]
        self.end = network.link_nodes[:, 1]
        t_idx = np.nonzero(self.is_tank & (role != 4) & (role != 1))[0]
        self.tank_self = t_idx
        self.tank_lam = np.array([max(-tank_kb.get(network.node_ids[i], 0.0) / 86400.0, 0.0)
                                  for i in t_idx])
        # ring size: the longest lag (levels) any edge reaches back, + the tank self term
        tau = tr.tau_s
        with np.errstate(invalid="ignore"):
            lag = np.nanmax(np.where(tr.src >= 0, tr.times[:, None] - tr.entry_s, 0.0)) \
                if tr.src.size else 0.0
        self.ring = int(min(tr.times.size, np.floor(np.nan_to_num(lag) / tau + 1e-9) + 3))


def _block(su: _Setup, j0: int, j1: int, thr: float) -> _Block:
    """Edges of the levels [j0, j1) (vectorised over the block; long because every edge kind
    of the block is built from the same gathered arrays, kept local for memory)."""
    tr = su.tr
    n, n_b, ring = su.n_nodes, su.n_b, su.ring
    tau, dt = tr.tau_s, su.dt
    lv = np.arange(j0, j1)
    nl = lv.size
    ex = tr.exit[j0:j1]
    sr = tr.src[j0:j1]
    ent = tr.entry_s[j0:j1]
    qa = np.abs(tr.flow[j0:j1])
    flowing = ex >= 0
    jj = np.broadcast_to(np.arange(nl)[:, None], ex.shape)
    sumin = np.bincount((jj[flowing] * n + ex[flowing]).astype(np.int64), weights=qa[flowing],
                        minlength=nl * n).reshape(nl, n)
    dem = tr.demand[j0:j1]
    denom = sumin + np.where(su.is_junction[None, :] & (dem < 0), -dem, 0.0)
    tvol = tr.tank_volume
    v_prev = np.nan_to_num(tvol[np.maximum(lv - 1, 0)])
    tank_den = np.where(su.is_tank[None, :], v_prev + tau * sumin * su.ff, 1.0)

    valid = flowing & (sr >= 0) & ~su.is_res[np.maximum(ex, 0)]
    jl, li = np.nonzero(valid)
    e = ex[jl, li].astype(np.int64)
    s_node = sr[jl, li].astype(np.int64)
    s_t = ent[jl, li]
    q_e = qa[jl, li]
    tank_e = su.is_tank[e]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(tank_e, tau * q_e * su.ff / tank_den[jl, e], q_e / denom[jl, e])
    w = np.nan_to_num(w) * tr.survive[j0:j1][jl, li]
    r = su.role[s_node]
    j_abs = jl + j0

    # ---- emissions (exact injection step of the entry time, split over the last tau)
    em = (r == 1) | (r == 2) | (r == 3)
    if em.any():
        s_em = s_t[em]
        k_em = np.ceil(s_em / dt - 1e-9).astype(np.int64) - 1
        w_em = w[em].copy()
        mass = r[em] == 3
        if mass.any():
            start, end = su.start, su.end
            lev_s = np.clip(np.round(s_em[mass] / tau).astype(np.int64), 0, tr.times.size - 1)
            fl = tr.flow[lev_s]
            up = np.where(fl > 0, start[None, :], np.where(fl < 0, end[None, :], -1))
            q_out = ((up == s_node[em][mass][:, None]) * np.abs(fl)).sum(axis=1) \
                * su.ff * LITRES_PER_VOLUME[su.net.si] * 60.0
            w_em[mass] = np.where(q_out > 0, w_em[mass] / np.maximum(q_out, 1e-300), 0.0)
        frac_in = np.clip((s_em - k_em * dt) / tau, 0.0, 1.0)
        last = su.n_steps - 1
        ek = np.concatenate([np.clip(k_em, 0, last), np.clip(k_em - 1, 0, last)])
        ew = np.concatenate([w_em * frac_in, w_em * (1 - frac_in)])
        ej = np.concatenate([jl[em], jl[em]])
        ecell = np.concatenate([e[em], e[em]]) * n_b + np.concatenate([su.bpos[s_node[em]]] * 2)
        ok = ew > 0
        ek, ew, ej, ecell = ek[ok], ew[ok], ej[ok], ecell[ok]
        key = ej * (n * n_b) + ecell
        o = np.argsort(key, kind="stable")
        key, ek, ew, ej, ecell = key[o], ek[o], ew[o], ej[o], ecell[o]
        first = np.ones(key.size, dtype=bool)
        first[1:] = key[1:] != key[:-1]
        st = np.flatnonzero(first)
        e_gain = np.add.reduceat(ew, st)
        kl = np.maximum.reduceat(_key(ek, ew, thr, True, su.n_steps), st)
        ke = np.maximum.reduceat(_key(ek, ew, thr, False, su.n_steps), st)
        cn, cb = ecell[st] // n_b, ecell[st] % n_b
        k_j = np.concatenate([ej[st], ej[st]])
        k_cell = np.concatenate([cn * 2 * n_b + cb, cn * 2 * n_b + n_b + cb])
        k_key = np.concatenate([kl, ke])
        o = np.argsort(k_j, kind="stable")
        k_j, k_cell, k_key = k_j[o], k_cell[o], k_key[o]
        k_bounds = np.searchsorted(k_j, np.arange(nl + 1))
        e_bounds = np.searchsorted(ej[st], np.arange(nl + 1))
        e_cell = ecell[st]
    else:
        e_bounds = np.zeros(nl + 1, dtype=np.int64)
        e_cell = np.zeros(0, dtype=np.int64)
        e_gain = np.zeros(0)
        k_key = np.zeros(0, dtype=np.int64)
        k_cell = np.zeros(0, dtype=np.int64)
        k_bounds = e_bounds

    # ---- pass-through edges: interpolation between the levels around the entry time
    lev, wt, jt2, nd, tg = interpolated_edges(r, s_t, tau, j_abs, w, s_node, e)
    # tank self terms (what stays in the tank from the previous level)
    if su.tank_self.size:
        t_idx = su.tank_self
        lv1 = lv[lv >= 1]
        if lv1.size:
            vp = np.nan_to_num(tvol[lv1 - 1][:, t_idx])
            den = tank_den[lv1 - j0][:, t_idx]
            alpha = np.nan_to_num(vp * np.exp(-su.tank_lam * tau)[None, :] / den).ravel()
            lj = np.repeat(lv1, t_idx.size)
            lt = np.tile(t_idx, lv1.size)
            ok = alpha > 0
            lev = np.concatenate([lev, lj[ok] - 1])
            wt = np.concatenate([wt, alpha[ok]])
            jt2 = np.concatenate([jt2, lj[ok]])
            nd = np.concatenate([nd, lt[ok]])
            tg = np.concatenate([tg, lt[ok]])
    same = lev >= jt2
    # past edges sorted by (level, tgt): gains as one CSR product per level (rows = nodes,
    # columns = flat history rows); tracking only along edges that can carry a significant
    # component (w >= thr: weights never grow along a path), reduced by segments
    pj, pl, pn, pt, pw = jt2[~same], lev[~same], nd[~same], tg[~same], wt[~same]
    key = (pj - j0) * n + pt
    o = np.argsort(key, kind="stable")
    pj, pl, pn, pt, pw, key = pj[o], pl[o], pn[o], pt[o], pw[o], key[o]
    p_row = (pl % ring) * n + pn
    p_bounds = np.searchsorted(pj - j0, np.arange(nl + 1))
    p_ptr = np.searchsorted(key, (np.arange(nl)[:, None] * n + np.arange(n + 1)[None, :]))
    p_ptr -= p_bounds[:-1, None]
    sig = pw >= thr
    t_key, t_row, t_w, t_j = key[sig], p_row[sig], pw[sig], pj[sig] - j0
    first = np.ones(t_key.size, dtype=bool)
    first[1:] = t_key[1:] != t_key[:-1]
    gst = np.flatnonzero(first)
    gid = np.cumsum(first) - 1
    g_tgt = t_key[gst] - t_j[gst] * n
    g_bounds = np.searchsorted(t_j[gst], np.arange(nl + 1))
    t_rel = gid - g_bounds[t_j]                  # group index within its level
    rank = np.arange(t_key.size) - gst[gid]      # position of the edge among its target's
    rk = t_j * (int(rank.max(initial=0)) + 1) + rank
    o = np.argsort(rk, kind="stable")          # per level: rank 0 of every group, rank 1, ...
    t_row, t_w, t_j, t_rel, rk = t_row[o], t_w[o], t_j[o], t_rel[o], rk[o]
    t_bounds = np.searchsorted(t_j, np.arange(nl + 1))
    r_first = np.ones(rk.size, dtype=bool)
    r_first[1:] = rk[1:] != rk[:-1]
    r_starts = np.flatnonzero(r_first)
    r_bounds = np.searchsorted(r_starts, t_bounds)
    t_cost = _cost(t_w)
    # same-level edges: generations (longest chain from a node fed only by past edges); a
    # same-level self-loop (water that entered a link from its exit node within the last tau, at
    # a flow reversal) is applied as the geometric sum 1 / (1 - w) once the node is final
    sj, sn, st_, sw = jt2[same] - j0, nd[same], tg[same], wt[same]
    loop = sn == st_
    lj_, ln_, lw_ = sj[loop], sn[loop], sw[loop]
    sj, sn, st_, sw = sj[~loop], sn[~loop], st_[~loop], sw[~loop]
    depth = _same_level_depth(sj, sn, st_, n, nl)
    if depth is None:
        # a directed cycle of same-level edges: water that went round short links within one
        # tracking interval (a flow reversal inside tau in a short link gives A -> B and B -> A
        # on the same level; epyt's ky10). Its edges are dropped (what they carry circulates
        # for less than tau between the cycle's nodes), the rest keeps its order.
        keep = _acyclic(sj, sn, st_, n, nl)
        sj, sn, st_, sw = sj[keep], sn[keep], st_[keep], sw[keep]
        depth = _same_level_depth(sj, sn, st_, n, nl)
        if depth is None:
            raise NetworkError("the tracking found a loop of links shorter than half a control "
                               "step that it could not break",
                               fix="report it with the .inp; a shorter control step may help")
    gen = depth[sj * n + st_]
    o = np.lexsort((st_, gen, sj))
    sj, sn, st_, sw, gen = sj[o], sn[o], st_[o], sw[o], gen[o]
    s_bounds = np.searchsorted(sj, np.arange(nl + 1))
    if lj_.size:
        key = lj_ * n + ln_
        uk, inv = np.unique(key, return_inverse=True)
        lsum = np.zeros(uk.size)
        np.add.at(lsum, inv.ravel(), lw_)
        lj_, ln_ = uk // n, uk % n
        lgen = depth[uk]
        o = np.lexsort((ln_, lgen, lj_))
        lj_, ln_, lgen = lj_[o], ln_[o], lgen[o]
        lfac = 1.0 / (1.0 - np.minimum(lsum[o], 0.999))
        lcost = _cost(lfac, allow_gain=True)
    else:
        lgen = np.zeros(0, dtype=np.int64)
        lfac = np.zeros(0)
        lcost = np.zeros(0, dtype=np.int32)
    l_bounds = np.searchsorted(lj_, np.arange(nl + 1))
    # per-level schedule of generations: (same-edge slice, self-loop slice) per generation
    top = int(max(gen.max(initial=0), lgen.max(initial=0))) + 1
    ks, kl_ = sj * top + gen, lj_ * top + lgen
    u = np.union1d(ks, kl_)
    sched = np.stack([np.searchsorted(ks, u), np.searchsorted(ks, u + 1),
                      np.searchsorted(kl_, u), np.searchsorted(kl_, u + 1)], axis=1).tolist()
    u_bounds = np.searchsorted(u // top, np.arange(nl + 1)).tolist()
    f32 = np.float32
    return _Block(j0, j1, p_row, pw.astype(f32), p_bounds, p_ptr, t_row, t_cost[:, None],
                  t_bounds, t_rel, r_starts, r_bounds, g_bounds, g_tgt, e_bounds, e_cell,
                  e_gain.astype(f32), k_bounds, k_cell, k_key, s_bounds, sn, st_,
                  sw.astype(f32)[:, None], _cost(sw)[:, None], gen,
                  l_bounds, ln_, lgen, lfac.astype(f32)[:, None], lcost[:, None], sched,
                  u_bounds)



def _same_level_depth(sj, sn, st_, n: int, nl: int) -> np.ndarray | None:
    """Generation of every (level, node) cell along the same-level edges (longest chain from a
    cell fed only by past edges), or None when the edges form a directed cycle."""
    depth = np.zeros(nl * n, dtype=np.int64)
    if not sj.size:
        return depth
    src_c, tgt_c = sj * n + sn, sj * n + st_
    for _ in range(n + 1):
        nd_ = depth.copy()
        np.maximum.at(nd_, tgt_c, depth[src_c] + 1)
        if np.array_equal(nd_, depth):
            return depth
        depth = nd_
    return None


def _acyclic(sj, sn, st_, n: int, nl: int) -> np.ndarray:
    """Mask of the same-level edges that are on no directed cycle (edges inside a strongly
    connected component of more than one cell are left out)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    src_c, tgt_c = sj * n + sn, sj * n + st_
    cells, inv = np.unique(np.concatenate([src_c, tgt_c]), return_inverse=True)
    a, b = inv[:src_c.size], inv[src_c.size:]
    g = csr_matrix((np.ones(a.size), (a, b)), shape=(cells.size, cells.size))
    _, comp = connected_components(g, directed=True, connection="strong")
    size = np.bincount(comp)
    return ~((comp[a] == comp[b]) & (size[comp[a]] > 1))

# Tracked components are packed in one integer: (step code) << 16 | weight code, the step code
# 1 + k (latest) or n_steps + 1 - k (earliest), the weight code 65535 - round(-ln(w) * SCALE)
# (w <= 1). The maximum then picks the latest (earliest) step and, among equal steps, the
# heaviest component; carrying a component along an edge of weight w subtracts the edge's
# integer cost round(-ln(w) * SCALE) — multiplication in the log domain, exact to 0.1 % per
# edge, in int32. 0 is "none".
SCALE = 1024.0
_LOW = 0xFFFF


def _cost(w, allow_gain: bool = False):
    c = np.round(-np.log(np.maximum(w, 1e-300)) * SCALE)
    return np.clip(c, -_LOW if allow_gain else 0, _LOW).astype(np.int32)


def _thr_code(thr: float) -> int:
    return int(_LOW - _cost(np.array([thr]))[0])


def _key(k, w, thr: float, latest: bool, n_steps: int):
    code = (1 + k) if latest else (n_steps + 1 - k)
    key = (code.astype(np.int64) << 16) | (_LOW - _cost(np.minimum(w, 1.0))).astype(np.int64)
    return np.where(w >= thr, key, 0)


def _carry(x, cost, thr_code: int):
    """Components ``x`` carried along edges of integer ``cost`` (>= 0)."""
    low = x & _LOW
    return np.where(low >= thr_code + cost, x - cost, 0)


def _decode(key, latest: bool, n_steps: int):
    code = key >> 16
    ok = key > 0
    k = np.where(ok, (code - 1) if latest else (n_steps + 1 - code), -1).astype(np.int32)
    w = np.exp(-(_LOW - (key & _LOW)) / SCALE)
    return k, np.where(ok, w, 0.0).astype(np.float32)


def _blocks(su: _Setup, thr: float, block_edges: int = 400_000):
    """The DP's edge blocks over the whole horizon, lazily."""
    n_lev = su.tr.times.size - 1
    per_block = max(1, block_edges // max(1, su.tr.exit.shape[1]))
    j = 1
    while j <= n_lev:
        blk = _block(su, j, min(n_lev + 1, j + per_block), thr)
        for name in ("p_bounds", "t_bounds", "e_bounds", "k_bounds", "r_bounds", "g_bounds"):
            setattr(blk, name, getattr(blk, name).tolist())
        yield blk
        j = blk.j1


def _column_batch(blk: _Block, n_all: int, c0: int, c1: int) -> _Block:
    """``blk`` with its emissions restricted to booster columns [c0, c1) (gains only)."""
    col = blk.e_cell % n_all
    keep = (col >= c0) & (col < c1)
    cell = (blk.e_cell // n_all) * (c1 - c0) + col - c0
    lev = np.repeat(np.arange(len(blk.e_bounds) - 1), np.diff(blk.e_bounds))
    out = _Block(**{**blk.__dict__})
    out.e_cell, out.e_gain = cell[keep], blk.e_gain[keep]
    out.e_bounds = np.searchsorted(lev[keep], np.arange(len(blk.e_bounds))).tolist()
    return out


def gains_batched(su: _Setup, targets_idx: np.ndarray, sample_every: int,
                  batch: int = 64) -> np.ndarray:
    """Gains only (no tracking) for many boosters, ``batch`` columns at a time so the history
    stays ring x N x batch; edge blocks are built once. Returns (m, targets, B) float32."""
    blocks = list(_blocks(su, 1.0))
    n_all = su.n_b
    parts = []
    for c0 in range(0, n_all, batch):
        c1 = min(n_all, c0 + batch)
        sub = [_column_batch(b, n_all, c0, c1) for b in blocks]
        g, _ = propagate_reach(su, targets_idx, sample_every, 1.0, track=False, blocks=sub,
                               n_cols=c1 - c0)
        parts.append(g)
    return np.concatenate(parts, axis=2)


def propagate_reach(su: _Setup, targets_idx: np.ndarray, sample_every: int, thr: float,
                    block_edges: int = 400_000, track: bool = True, blocks=None,
                    n_cols: int | None = None):
    """Run the DP; return gains (m, targets, B) and tracked keys (m, targets, 2B: latest |
    earliest) at every control time. ``blocks``/``n_cols``: precomputed edge blocks whose
    emission cells index ``n_cols`` columns (see :func:`gains_batched`)."""
    import scipy.sparse as sp
    tr = su.tr
    n, n_b, ring = su.n_nodes, (n_cols or su.n_b), su.ring
    n_lev = tr.times.size - 1
    kdt = np.int32 if su.n_steps + 2 < (1 << 15) else np.int64
    gh = np.zeros((ring * n, n_b), dtype=np.float32)
    kh = np.zeros((ring * n if track else n, 2 * n_b), dtype=kdt)   # tracking keys
    n_m = n_lev // sample_every
    nt = targets_idx.size
    out_g = np.zeros((n_m + 1, nt, n_b), dtype=np.float32)
    out_k = np.zeros((n_m + 1, nt, 2 * n_b) if track else (0, nt, 0), dtype=kdt)
    tc = _thr_code(thr)
    for blk in (blocks if blocks is not None else _blocks(su, thr, block_edges)):
        for jl in range(blk.j1 - blk.j0):
            jj = blk.j0 + jl
            base = (jj % ring) * n
            g = gh[base:base + n]
            kk = kh[base:base + n] if track else kh
            a, b = blk.p_bounds[jl], blk.p_bounds[jl + 1]
            if (b - a) * n_b > 16384:
                m_ = sp.csr_array((blk.p_w[a:b], blk.p_row[a:b], blk.p_ptr[jl]),
                                  shape=(n, ring * n))
                g[:] = m_ @ gh
            else:
                g.fill(0)
                if b > a:
                    ptr = blk.p_ptr[jl]
                    nz = np.flatnonzero(ptr[1:] > ptr[:-1])
                    g[nz] = np.add.reduceat(gh[blk.p_row[a:b]] * blk.p_w[a:b, None], ptr[nz],
                                            axis=0)
            if track:
                kk.fill(0)
            a, b = blk.t_bounds[jl], blk.t_bounds[jl + 1]
            if b > a and track:
                x = _carry(kh[blk.t_row[a:b]], blk.t_cost[a:b], tc)
                rs = (blk.r_starts[blk.r_bounds[jl]:blk.r_bounds[jl + 1]] - a).tolist()
                rs.append(b - a)
                res = x[:rs[1]]
                rel = blk.t_rel[a:b]
                for r0, r1 in zip(rs[1:-1], rs[2:]):
                    gi = rel[r0:r1]
                    res[gi] = np.maximum(res[gi], x[r0:r1])
                kk[blk.g_tgt[blk.g_bounds[jl]:blk.g_bounds[jl + 1]]] = res
            a, b = blk.e_bounds[jl], blk.e_bounds[jl + 1]
            if b > a:
                g.reshape(-1)[blk.e_cell[a:b]] += blk.e_gain[a:b]
                if track:
                    a, b = blk.k_bounds[jl], blk.k_bounds[jl + 1]
                    kf = kk.reshape(-1)
                    c = blk.k_cell[a:b]
                    kf[c] = np.maximum(kf[c], blk.k_key[a:b])
            for sa, sb, la, lb in blk.sched[blk.u_bounds[jl]:blk.u_bounds[jl + 1]]:
                if sb > sa:
                    src = blk.s_src[sa:sb]
                    tgt = blk.s_tgt[sa:sb]
                    np.add.at(g, tgt, g[src] * blk.s_w[sa:sb])
                    if track:
                        np.maximum.at(kk, tgt, _carry(kk[src], blk.s_cost[sa:sb], tc))
                if lb > la:
                    nodes = blk.l_node[la:lb]
                    g[nodes] *= blk.l_fac[la:lb]
                    if track:
                        x = kk[nodes]
                        low = x & _LOW
                        up = np.minimum(low - blk.l_cost[la:lb], _LOW)
                        kk[nodes] = np.where(x > 0, x - low + up, 0)
            if jj % sample_every == 0:
                m = jj // sample_every
                out_g[m] = g[targets_idx]
                if track:
                    out_k[m] = kk[targets_idx]
    return out_g, out_k


def reach(network: Network, state: OperationalState, boosters: Sequence[str | Booster],
          targets: Sequence[str], control_step_s: float | None = None,
          n_steps: int | None = None, *, tau_s: float | None = None,
          booster_types: Sequence[str] | None = None, quality: Quality | None = None,
          min_coef: float = DEFAULT_MIN_COEF, track: bool = True) -> Reach:
    """Per-booster gains and arrival tracking of ``state`` (same arguments as
    :func:`dwqc_cli.partition.path_kernel`; ``min_coef``: weight from which an arriving
    component counts for the delay range; ``track=False``: gains only, no delays)."""
    ts = tracking_setup(network, state, boosters, targets, control_step_s, n_steps, tau_s,
                        booster_types, quality)
    dt, n_steps, ids, tps, targets = ts.dt, ts.n_steps, list(ts.ids), list(ts.tps), ts.targets
    tau, ratio, tr, tank_kb, masked = ts.tau, ts.ratio, ts.transport, ts.tank_kb, ts.masked
    del ts
    su = _Setup(network, tr, ids, tps, masked, tank_kb, dt, n_steps)
    del tr
    t_idx = np.array([network.node_index(t) for t in targets], dtype=np.int64)
    if not track and len(ids) > GAIN_BATCH:
        g, keys = gains_batched(su, t_idx, ratio, GAIN_BATCH), None
    else:
        g, keys = propagate_reach(su, t_idx, ratio, min_coef, track=track)
    tr_ = lambda x: np.ascontiguousarray(np.transpose(x, (2, 1, 0)))  # noqa: E731
    g = tr_(g)
    n_b = len(ids)
    if track:
        kl, wl = (tr_(x) for x in _decode(keys[:, :, :n_b], True, n_steps))
        ke, we = (tr_(x) for x in _decode(keys[:, :, n_b:], False, n_steps))
    else:     # no arrivals tracked: read-only "none" views, no memory
        kl = ke = np.broadcast_to(np.int32(-1), g.shape)
        wl = we = np.broadcast_to(np.float32(0), g.shape)
    # a target that is itself a booster reports its outlet: u(m-1) (SETPOINT: only that)
    m = np.arange(n_steps + 1)
    for n, tid in enumerate(targets):
        if tid in ids and not track:
            b = ids.index(tid)
            if tps[b] == "SETPOINT":
                g[:, n, :] = 0
            g[b, n, 1:] += 1.0
        elif tid in ids:
            b = ids.index(tid)
            if tps[b] == "SETPOINT":
                for x, v in ((g, 0), (kl, -1), (ke, -1), (wl, 0), (we, 0)):
                    x[:, n, :] = v
            g[b, n, 1:] += 1.0
            kl[b, n, 1:] = m[1:] - 1
            wl[b, n, 1:] = 1.0
            ke[b, n, 1:] = np.where(ke[b, n, 1:] >= 0, ke[b, n, 1:], m[1:] - 1)
            we[b, n, 1:] = np.where(we[b, n, 1:] > 0, we[b, n, 1:], 1.0)
    disc = tuple(sorted(set(state.disconnected) & (set(targets) | set(ids))))
    return Reach(state=state.name, boosters=ids, booster_types=tps, targets=targets,
                 control_step_s=dt, n_steps=n_steps, tau_s=tau, min_coef=min_coef, gain=g,
                 k_latest=kl, k_earliest=ke, w_latest=wl, w_earliest=we, disconnected=disc,
                 warnings=state.warnings, meta={"masked": sorted(masked), "ring": su.ring})
