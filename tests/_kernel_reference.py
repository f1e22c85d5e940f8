"""The path kernel's original propagation (a growing store of every G_j row, duplicates summed
by sorting), kept as the reference the sparse-product route in
:mod:`dwqc_cli.partition.kernel` must reproduce (tests/test_kernel_reference.py)."""

from __future__ import annotations

import numpy as np

from dwqc_cli.partition.kernel import _by_level, _edges

class _History:
    """All G_j rows in one growing store: row (j, node) -> slice of (col, value) arrays."""

    def __init__(self, n_lev: int, n_nodes: int):
        self.start = np.zeros((n_lev + 1, n_nodes), dtype=np.int64)
        self.count = np.zeros((n_lev + 1, n_nodes), dtype=np.int32)
        self.cols = np.zeros(1 << 16, dtype=np.int64)
        self.vals = np.zeros(1 << 16)
        self.size = 0
        self.n_nodes = n_nodes

    def append(self, j: int, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> None:
        """Store level j; ``rows`` sorted ascending."""
        nnz = rows.size
        if self.size + nnz > self.cols.size:
            cap = max(self.cols.size * 2, self.size + nnz)
            self.cols = np.resize(self.cols, cap)
            self.vals = np.resize(self.vals, cap)
        self.cols[self.size:self.size + nnz] = cols
        self.vals[self.size:self.size + nnz] = vals
        cnt = np.bincount(rows, minlength=self.n_nodes)
        self.start[j] = self.size + np.cumsum(cnt) - cnt
        self.count[j] = cnt
        self.size += nnz

    def gather(self, lev: np.ndarray, node: np.ndarray, w: np.ndarray, tgt: np.ndarray):
        """Entries w * G_lev[node] placed in row tgt (unreduced)."""
        ct = self.count[lev, node].astype(np.int64)
        tot = int(ct.sum())
        if tot == 0:
            return _EMPTY
        st = self.start[lev, node]
        offs = np.cumsum(ct) - ct
        idx = np.repeat(st - offs, ct) + np.arange(tot)
        return np.repeat(tgt, ct), self.cols[idx], self.vals[idx] * np.repeat(w, ct)


_EMPTY = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))


def _reduce(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, n_cols: int, prune: float):
    """Sum duplicate (row, col) entries, drop |v| < prune; result sorted by (row, col)."""
    if rows.size == 0:
        return _EMPTY
    key = rows * n_cols + cols
    o = np.argsort(key, kind="stable")
    ks = key[o]
    first = np.ones(ks.size, dtype=bool)
    first[1:] = ks[1:] != ks[:-1]
    starts = np.nonzero(first)[0]
    v = np.add.reduceat(vals[o], starts)
    k = ks[starts]
    keep = np.abs(v) >= prune
    k, v = k[keep], v[keep]
    return k // n_cols, k % n_cols, v


def _expand(x_rows, x_cols, x_vals, a_ptr, a_cnt, a_tgt, a_w):
    """One same-level step: entries of X at node r pushed along the edges leaving r."""
    ct = a_cnt[x_rows]
    tot = int(ct.sum())
    if tot == 0:
        return _EMPTY
    st = a_ptr[x_rows]
    offs = np.cumsum(ct) - ct
    idx = np.repeat(st - offs, ct) + np.arange(tot)
    return a_tgt[idx], np.repeat(x_cols, ct), np.repeat(x_vals, ct) * a_w[idx]


def propagate(network, tr, boosters,
              btypes, masked, tank_kb, *,
              n_cols: int, col_of, dt: float, sample_every: int, rows: np.ndarray,
              prune: float = 1e-6):
    """Run the DP; return, for each control time t_m (m = 1..), the entries (row index into
    ``rows``, column, value) of G at that time."""
    n_nodes = network.n_nodes
    n_lev = tr.times.size - 1
    past, same, emis = _edges(network, tr, boosters, btypes, masked, tank_kb, col_of, dt)
    po, pb = _by_level(past.j, n_lev)
    so, sb = _by_level(same.j, n_lev)
    eo, eb = _by_level(emis[0], n_lev)
    p_lev, p_node, p_w, p_tgt = past.lev[po], past.node[po], past.w[po], past.tgt[po]
    e_tgt, e_col, e_w = emis[1][eo], emis[2][eo].astype(np.int64), emis[3][eo]
    s_src, s_tgt, s_w = same.node[so], same.tgt[so], same.w[so]
    hist = _History(n_lev, n_nodes)
    for j in range(1, n_lev + 1):
        a, b = pb[j], pb[j + 1]
        r_, c_, v_ = hist.gather(p_lev[a:b], p_node[a:b], p_w[a:b], p_tgt[a:b])
        a, b = eb[j], eb[j + 1]
        if b > a:
            r_ = np.concatenate([r_, e_tgt[a:b]])
            c_ = np.concatenate([c_, e_col[a:b]])
            v_ = np.concatenate([v_, e_w[a:b]])
        r_, c_, v_ = _reduce(r_, c_, v_, n_cols, prune)
        a, b = sb[j], sb[j + 1]
        if b > a and r_.size:
            src = s_src[a:b]
            o = np.argsort(src, kind="stable")
            a_tgt, a_w = s_tgt[a:b][o], s_w[a:b][o]
            a_cnt = np.bincount(src, minlength=n_nodes)
            a_ptr = np.cumsum(a_cnt) - a_cnt
            parts = [(r_, c_, v_)]
            x = (r_, c_, v_)
            for _ in range(min(n_nodes, 200)):
                x = _expand(*x, a_ptr, a_cnt, a_tgt, a_w)
                if x[0].size == 0:
                    break
                x = _reduce(*x, n_cols, prune)
                if x[0].size == 0:
                    break
                parts.append(x)
            if len(parts) > 1:
                r_, c_, v_ = _reduce(*(np.concatenate(p) for p in zip(*parts)), n_cols, prune)
        hist.append(j, r_, c_, v_)
    out = []
    pos = np.arange(rows.size)
    for j in range(sample_every, n_lev + 1, sample_every):
        out.append(hist.gather(np.full(rows.size, j), rows, np.ones(rows.size), pos))
    return out

