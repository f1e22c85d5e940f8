"""Sparse building blocks of the path kernel's dynamic programme (:mod:`.kernel`): products and
sums of CSR matrices held as raw (indptr, indices, data) arrays, and the store of the rows later
tracking levels still read. Raw arrays because the programme makes thousands of small products
per kernel: scipy's matrix objects cost more per call than the products themselves.
"""

from __future__ import annotations

import numpy as np

try:            # scipy's compiled sparse product and sum on raw CSR arrays (no wrapper per call)
    from scipy.sparse._sparsetools import csr_matmat as _csr_matmat
    from scipy.sparse._sparsetools import csr_plus_csr as _csr_plus_csr
except ImportError:     # pragma: no cover - a scipy without them: the public operations below
    _csr_matmat = _csr_plus_csr = None


def matmat(n_rows: int, n_cols: int, a: tuple, b: tuple) -> tuple:
    """Product of two CSR matrices given as raw arrays.

    Parameters
    ----------
    n_rows, n_cols : int
        Rows of ``a`` and columns of ``b``.
    a, b : tuple of (indptr, indices, data)
        int64 index arrays. Only the rows of ``b`` that ``a`` reads need valid ``indptr``
        entries; the arrays of ``b`` may run past its entries (a store's spare capacity).

    Returns
    -------
    tuple of (indptr, indices, data)
        The product; each output entry sums its terms in ``a``'s entry order, then ``b``'s
        (the SMMP algorithm), exact zeros dropped, columns unsorted within a row.
    """
    ap, aj, ax = a
    bp, bj, bx = b
    if _csr_matmat is None:     # a scipy without the compiled module: its public product
        from scipy.sparse import csr_matrix
        n_b = int(aj.max()) + 1 if aj.size else 0
        bp = bp[:n_b + 1] - bp[0] if n_b else np.zeros(1, dtype=np.int64)
        lo = int(b[0][0]) if n_b else 0
        c = (csr_matrix((ax, aj, ap), shape=(n_rows, n_b))
             @ csr_matrix((bx[lo:lo + bp[-1]], bj[lo:lo + bp[-1]], bp),
                          shape=(n_b, n_cols))).tocsr()
        c.eliminate_zeros()
        return c.indptr.astype(np.int64), c.indices.astype(np.int64), c.data
    nnz = min(int((bp[aj + 1] - bp[aj]).sum()), n_rows * n_cols)    # flops bound the nnz
    cp = np.empty(n_rows + 1, dtype=np.int64)
    cj = np.empty(nnz, dtype=np.int64)
    cx = np.empty(nnz)
    _csr_matmat(n_rows, n_cols, ap, aj, ax, bp, bj, bx, cp, cj, cx)
    return cp, cj[:cp[-1]], cx[:cp[-1]]


def pruned(g: tuple, prune: float) -> tuple:
    """CSR ``g`` without the entries below ``prune`` in magnitude."""
    gp, gj, gx = g
    keep = np.abs(gx) >= prune
    if keep.all():
        return g
    cs = np.concatenate([[0], np.cumsum(keep)])
    return cs[gp], gj[keep], gx[keep]


def plus(a: tuple, b: tuple, n_rows: int, n_cols: int) -> tuple:
    """Sum of two CSR matrices given as raw arrays.

    Parameters
    ----------
    a, b : tuple of (indptr, indices, data)
        ``n_rows`` rows each, int64 index arrays; columns may be unsorted within a row.
    n_rows, n_cols : int
        The matrices' shape.

    Returns
    -------
    tuple of (indptr, indices, data)
        ``a + b``: each entry a's plus b's, exact zeros dropped, columns unsorted within a
        row.
    """
    if _csr_plus_csr is None:       # pragma: no cover - a scipy without the compiled module
        return summed([a, b], n_rows, n_cols)
    ap, aj, ax = a
    bp, bj, bx = b
    nnz = int(ap[-1] - ap[0] + bp[-1] - bp[0])
    cp = np.empty(n_rows + 1, dtype=np.int64)
    cj = np.empty(nnz, dtype=np.int64)
    cx = np.empty(nnz)
    _csr_plus_csr(n_rows, n_cols, ap, aj, ax, bp, bj, bx, cp, cj, cx)
    return cp, cj[:cp[-1]], cx[:cp[-1]]


def summed(parts: list, n_rows: int, n_cols: int) -> tuple:
    """CSR sum of the CSR ``parts`` (each n_rows rows), each entry summed in part order."""
    p = len(parts)
    nz = np.cumsum([0] + [int(x[0][-1]) for x in parts])
    bp = np.concatenate([x[0][:-1] + o for x, o in zip(parts, nz)] + [nz[-1:]])
    bj = np.concatenate([x[1] for x in parts])
    bx = np.concatenate([x[2] for x in parts])
    sj = (np.arange(p)[None, :] * n_rows + np.arange(n_rows)[:, None]).ravel()
    return matmat(n_rows, n_cols, (np.arange(n_rows + 1) * p, sj, np.ones(sj.size)),
                   (bp, bj, bx))


class Store:
    """The rows later levels still read, as one CSR matrix: first the n_cols unit rows (an
    emission of column c reads row c), then the G_j rows, row ``n_cols + j * n_nodes + node``
    (empty once the last past edge reading it has run: the store is compacted before it
    grows). Rows of levels not yet stored are undefined (no product reads them).

    Parameters
    ----------
    n_lev, n_nodes, n_cols : int
        Tracking levels (after level 0), network nodes, columns (booster, step).
    last_use : np.ndarray
        ((n_lev + 1) * n_nodes,) int64: the last level whose past edges read (level, node)
        row ``level * n_nodes + node``; -1 when none does.
    """

    def __init__(self, n_lev: int, n_nodes: int, n_cols: int, last_use: np.ndarray):
        self.n_nodes, self.n_cols, self.last_use = n_nodes, n_cols, last_use
        self.indptr = np.full(n_cols + (n_lev + 1) * n_nodes + 1, n_cols, dtype=np.int64)
        self.indptr[:n_cols + 1] = np.arange(n_cols + 1)
        cap = max(n_cols, 1 << 16)
        self.cols, self.vals = np.zeros(cap, dtype=np.int64), np.zeros(cap)
        self.cols[:n_cols], self.vals[:n_cols] = np.arange(n_cols), 1.0
        self.size, self.dead = n_cols, 0
        self.dies = np.zeros(n_lev + 2, dtype=np.int64)    # entries no longer read after level j

    def csr(self) -> tuple:
        return self.indptr, self.cols, self.vals

    def append(self, j: int, g: tuple) -> None:
        """Store level j (CSR of n_nodes rows)."""
        gp, gj, gx = g
        nnz = int(gp[-1])
        if self.size + nnz > self.cols.size:
            if self.dead * 2 > self.size:
                self._compact(j)
            if self.size + nnz > self.cols.size:
                cap = max(2 * self.cols.size, self.size + nnz)
                self.cols = _grown(self.cols, cap, self.size)
                self.vals = _grown(self.vals, cap, self.size)
        self.cols[self.size:self.size + nnz] = gj
        self.vals[self.size:self.size + nnz] = gx
        r0 = self.n_cols + j * self.n_nodes
        self.indptr[r0 + 1:r0 + self.n_nodes + 1] = self.size + gp[1:]
        self.size += nnz
        lu = self.last_use[j * self.n_nodes:(j + 1) * self.n_nodes]
        np.add.at(self.dies, np.maximum(lu, j), np.diff(gp))
        self.dead += int(self.dies[j])

    def _compact(self, j: int) -> None:
        """Drop the rows no level after ``j - 1`` reads (called before level j is stored)."""
        n = self.n_cols + j * self.n_nodes
        ln = np.diff(self.indptr[:n + 1])
        ln[self.n_cols:][self.last_use[:j * self.n_nodes] < j] = 0
        tot = int(ln.sum())
        ptr = np.concatenate([[0], np.cumsum(ln)])
        idx = np.repeat(self.indptr[:n] - ptr[:-1], ln) + np.arange(tot)
        self.cols[:tot] = self.cols[idx]       # idx[i] >= i: in place
        self.vals[:tot] = self.vals[idx]
        self.indptr[:n + 1] = ptr
        self.size, self.dead = tot, 0
        self.dies[:j] = 0


def _grown(a: np.ndarray, cap: int, size: int) -> np.ndarray:
    out = np.empty(cap, dtype=a.dtype)
    out[:size] = a[:size]
    return out


def level_csr(j_of: np.ndarray, tgt: np.ndarray, *cols, n_nodes: int):
    """Sort entries by (level, target row), stably; return the sorted key and arrays and a
    function giving level j's CSR (indptr over n_nodes rows, then the column arrays)."""
    key = j_of * n_nodes + tgt
    o = np.argsort(key, kind="stable")
    ks = key[o]
    arrs = [c[o] for c in cols]
    rows = np.arange(n_nodes + 1)

    def level(j: int):
        ptr = np.searchsorted(ks, j * n_nodes + rows)
        a, b = ptr[0], ptr[-1]
        return (ptr - a, *(x[a:b] for x in arrs))
    return level
