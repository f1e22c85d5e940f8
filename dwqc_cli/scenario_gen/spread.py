"""Spreading nodes over a network: farthest-point sampling on hop distance (candidate boosters,
monitored-node pools)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path

from dwqc_cli.plant import Network


def _adjacency(net: Network):
    a, b = net.link_nodes[:, 0], net.link_nodes[:, 1]
    n = net.n_nodes
    data = np.ones(2 * len(a), dtype=np.int8)
    return coo_matrix((data, (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()


def farthest_points(net: Network, pool: Sequence[int], k: int, seeds: Sequence[int] = ()) -> list[int]:
    """``k`` node indices of ``pool`` spread by farthest-point sampling on hop distance (one
    unweighted BFS per pick; unreachable nodes count as farthest). ``seeds`` start the
    distance field (e.g. boosters) without being picked."""
    pool = np.asarray(list(pool), dtype=np.int64)
    if k <= 0 or pool.size == 0:
        return []
    if k >= pool.size:
        return pool.tolist()
    adj = _adjacency(net)
    dist = np.full(net.n_nodes, np.inf)

    def relax(src: int) -> None:
        d = shortest_path(adj, unweighted=True, indices=src, directed=False)
        np.minimum(dist, d, out=dist)

    picked: list[int] = []
    for s in seeds:
        relax(int(s))
    if not seeds:  # start at the pool node farthest from the first one (a periphery node)
        d0 = shortest_path(adj, unweighted=True, indices=int(pool[0]), directed=False)[pool]
        first = int(pool[int(np.argmax(np.where(np.isfinite(d0), d0, -1)))])
        picked.append(first)
        relax(first)
    while len(picked) < k:
        d = dist[pool]
        d = np.where(np.isfinite(d), d, 1e9)
        d[np.isin(pool, picked)] = -1
        nxt = int(pool[int(np.argmax(d))])
        if d.max() < 0:
            break
        picked.append(nxt)
        relax(nxt)
    return picked
