"""Structure editing: the joined estimate of kernel rows and widened rows is what estimating
the joined structure gives, and terms merge in (kind, row, k, b, d) order with priors summed."""

from __future__ import annotations

import numpy as np

from dwqc_cli.identify.estimate import estimate
from dwqc_cli.identify.structure import Structure
from dwqc_cli.identify.structure_edit import _merged, _rows_of, _widen


def _toy(seed: int = 0):
    rng = np.random.default_rng(seed)
    E, K, B, R = 14, 24, 2, 3
    X = rng.uniform(0.1, 0.6, size=(E, K, B))
    terms = [(k, r, b, d) for r in range(R) for k in range(3, K) for b in range(B)
             for d in (1, 2) if (r + b + d) % 2 == 0 or r == 2]
    k, row, b, d = (np.array(x) for x in zip(*terms))
    prior = rng.uniform(0.05, 0.5, size=k.size)
    Y = np.zeros((E, K, R))
    np.add.at(Y, (slice(None), k, row), (X[:, k - d, b] * prior))
    Y += rng.normal(0, 0.002, size=Y.shape) + 0.05
    outs = Structure(k=k, row=row, b=b, d=d, prior=prior, kind=np.zeros_like(k),
                     source="toy")
    return outs, X, Y, R, K


def test_joined_rows_equal_the_joined_estimate():
    outs, X, Y, R, K = _toy()
    act, use = np.ones_like(X, dtype=bool), np.ones_like(Y, dtype=bool)
    wide = _widen(outs, 1, K)
    eo = estimate(outs.k, outs.row, outs.b, outs.d, outs.prior, R, X, act, Y, use)
    ew = estimate(wide.k, wide.row, wide.b, wide.d, wide.prior, R, X, act, Y, use)
    rows = np.array([1])
    keep0, keep1 = ~np.isin(outs.row, rows), np.isin(wide.row, rows)
    s = [np.concatenate([getattr(outs, a)[keep0], getattr(wide, a)[keep1]])
         for a in ("k", "row", "b", "d", "prior")]
    direct = estimate(*s, R, X, act, Y, use)
    joined = _rows_of(eo, keep0, ew, keep1, rows)
    for f in ("nominal", "lo", "hi", "ls", "free", "free_lo", "free_hi", "free_ls", "n_used",
              "loo_rms"):
        assert np.allclose(getattr(joined, f), getattr(direct, f), rtol=0, atol=1e-12), f
    assert not np.allclose(ew.free[:, 0], eo.free[:, 0], atol=1e-9)   # the rows do differ


def test_merged_sorts_and_sums_like_unique_rows():
    rng = np.random.default_rng(1)
    cols = [rng.integers(0, n, size=500) for n in (2, 4, 30, 3, 6)]
    c = rng.uniform(size=500)
    s = _merged(*cols, c, "toy")
    key = np.stack(cols, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    prior = np.zeros(len(uniq))
    np.add.at(prior, inv.ravel(), c)
    assert np.array_equal(np.stack([s.kind, s.row, s.k, s.b, s.d], axis=1), uniq)
    assert np.array_equal(s.prior, prior)


def test_refit_of_changed_groups_equals_the_full_fit():
    from dwqc_cli.identify.structure_edit import _refit_changed
    outs, X, Y, R, K = _toy(2)
    act, use = np.ones_like(X, dtype=bool), np.ones_like(Y, dtype=bool)

    def fit(s):
        return estimate(s.k, s.row, s.b, s.d, s.prior, R, X, act, Y, use)
    eo = fit(outs)
    # two (row, step) groups gain a neighbour delay, prior 0 (what augmentation adds)
    add = [(7, 0, 1, 3), (12, 2, 0, 3)]
    k, row, b, d = (np.array(x) for x in zip(*add))
    new = _merged(np.zeros(outs.k.size + 2, dtype=int), np.concatenate([outs.row, row]),
                  np.concatenate([outs.k, k]), np.concatenate([outs.b, b]),
                  np.concatenate([outs.d, d]), np.concatenate([outs.prior, np.zeros(2)]), "toy")
    got, full = _refit_changed(outs, eo, new, fit), fit(new)
    for f in ("nominal", "lo", "hi", "ls", "free", "free_lo", "free_hi", "free_ls", "n_used",
              "loo_rms"):
        assert np.allclose(getattr(got, f), getattr(full, f), rtol=0, atol=1e-12), f
    assert not np.allclose(full.free[7, 0], eo.free[7, 0], atol=1e-9)   # that group moved
