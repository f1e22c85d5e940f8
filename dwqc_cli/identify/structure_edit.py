"""Editing the identification structure of a state: the path-kernel (or tracking) structure,
widened delays, transition-step unions, residual-driven augmentation and pruning.

A term is (kind, row, output step k, booster b, delay d, prior): kind 0 an output row
(monitored node), kind 1 an inflow row (SETPOINT booster inlet); delays in control steps."""

from __future__ import annotations

import time

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.identify.estimate import Estimate, estimate
from dwqc_cli.identify.structure import Structure, tracking_structure
from dwqc_cli.plant import Network, simulate_hydraulics


def _merged(kd, row, k, b, d, c, source: str) -> Structure:
    """The Structure of terms (kind, row, output step k, booster b, delay d) with priors ``c``,
    duplicates merged (priors summed in input order), sorted by (kind, row, k, b, d)."""
    cols = [np.asarray(x, dtype=np.int64) for x in (kd, row, k, b, d)]
    c = np.asarray(c, dtype=float)
    radix = [int(x.max()) + 1 if x.size else 1 for x in cols]
    if cols[0].size and min(int(x.min()) for x in cols) >= 0 and np.prod(
            np.array(radix, dtype=float)) < 2.0 ** 62:
        key = cols[0]
        for x, r in zip(cols[1:], radix[1:]):      # mixed radix: the lexicographic order
            key = key * r + x
        ukey, inv = np.unique(key, return_inverse=True)
        uniq = np.empty((ukey.size, 5), dtype=np.int64)
        for i in range(4, -1, -1):
            uniq[:, i] = ukey % radix[i]
            ukey = ukey // radix[i]
    else:
        uniq, inv = np.unique(np.stack(cols, axis=1).reshape(-1, 5), axis=0,
                              return_inverse=True)
    prior = np.zeros(len(uniq))
    np.add.at(prior, inv.ravel(), c)
    return Structure(k=uniq[:, 2], row=uniq[:, 1], b=uniq[:, 3], d=uniq[:, 4], prior=prior,
                     kind=uniq[:, 0], source=source)


def _structure(kind: str, scenario: Scenario, net: Network, faults: list, duration: float,
               dt: float, K: int, name: str, widen: int | None = None) -> tuple[Structure, float]:
    t0 = time.perf_counter()
    bidx = [net.node_index(b) for b in scenario.booster_ids]
    if kind == "kernel":
        try:
            from dwqc_cli.hydraulics import state_hydraulics
            from dwqc_cli.partition import path_kernel
        except ImportError:
            kind = "tracking"
    if kind == "kernel":
        st = state_hydraulics(net, faults, duration_s=duration, control_step_s=dt,
                              scenario=scenario, name=name)
        pk = path_kernel(net, st, scenario.boosters, scenario.monitored_ids, dt, K)
        parts = []
        for kd, t in ((0, pk.terms), (1, pk.inflow)):
            k = t.out_step
            ok = (k < K) & (k >= 1)
            parts.append((k[ok], t.row[ok], t.b[ok], t.d[ok], t.coef[ok],
                          np.full(ok.sum(), kd)))
        k, row, b, d, c, kd = (np.concatenate(x) for x in zip(*parts))
        s = _merged(kd, row, k, b, d, c, "partition.path_kernel")
        widen = 1 if widen is None else widen
    else:
        held = [f.model_copy(update={"start": 0.0, "end": None}) for f in faults]
        hyd = simulate_hydraulics(net.path, held, duration_s=duration, control_step_s=dt,
                                  scenario=scenario, network=net, hold=False)
        s = tracking_structure(net, hyd, booster_nodes=bidx,
                               setpoint=np.array([b.type == "SETPOINT" for b in scenario.boosters]),
                               monitored_nodes=[net.node_index(m) for m in scenario.monitored_ids],
                               control_step_s=dt, n_steps=K)
        widen = 0 if widen is None else widen
    return _widen(s, widen, K), time.perf_counter() - t0


def _widen(s: Structure, widen: int, K: int) -> Structure:
    """Add, for every term, the same injection step arriving ``widen`` samples earlier/later
    (prior 0): EPANET's arrival may fall a sample either side of the tracked one."""
    if widen <= 0 or len(s.k) == 0:
        return s
    sh = np.arange(-widen, widen + 1)
    n0 = s.k.size
    k = np.tile(s.k, sh.size) + np.repeat(sh, n0)
    d = np.tile(s.d, sh.size) + np.repeat(sh, n0)
    row, b, kd = (np.tile(x, sh.size) for x in (s.row, s.b, s.kind))
    c = np.concatenate([s.prior * (1.0 if x == 0 else 0.0) for x in sh])
    ok = (k >= 1) & (k < K) & (d >= 1)
    return _merged(kd[ok], row[ok], k[ok], b[ok], d[ok], c[ok], s.source)


def _time_union(s: Structure, reach: int, K: int, kinds: tuple[int, ...] = (0,),
                gain_jump: float = 0.1) -> Structure:
    """At *transition steps* add to an output step k of a row the (booster, delay) pairs its
    neighbouring steps k +- 1..reach carry (prior 0). A transition step is one where some
    booster's summed prior on the row changes by >= ``gain_jump`` from k-1 or to k+1 (a pump or
    tank switch re-routes the water inside the step): EPANET's sample can fall on either side of
    the switch, and without the neighbours' terms the free term absorbs a booster's share.
    Also a step where a booster's mean delay on the row drifts by >= 1 step on both sides
    (same direction): the sample mixes departures the neighbouring steps carry.
    Elsewhere the structure is left alone (more terms would only cost variance)."""
    if reach <= 0 or len(s.k) == 0:
        return s
    m = np.isin(s.kind, kinds)
    R = int(s.row.max()) + 1
    nb = int(s.b.max()) + 1
    nk = 2
    gain = np.zeros((nk, R, K + 1, nb))
    np.add.at(gain, (s.kind[m], s.row[m], s.k[m], s.b[m]), s.prior[m])
    dg = np.abs(np.diff(gain, axis=2)).max(axis=3)          # (nk, R, K): change k -> k+1
    flag = np.zeros((nk, R, K + 1), bool)
    flag[:, :, :-1] |= dg >= gain_jump
    flag[:, :, 1:] |= dg >= gain_jump
    # sustained delay drift: a booster's (gain-weighted) mean delay on the row moves by >= 1
    # step from k-1 to k and again from k to k+1 in the same direction (the flow accelerates
    # or slows inside the steps): the sample mixes departures the kernel puts at k-1 or k+1
    dsum = np.zeros((nk, R, K + 1, nb))
    np.add.at(dsum, (s.kind[m], s.row[m], s.k[m], s.b[m]), s.prior[m] * s.d[m])
    big = gain >= 0.2
    mdel = np.where(big, dsum / np.where(big, gain, 1.0), np.nan)
    dd = np.diff(mdel, axis=2)                                   # (nk, R, K, nb)
    with np.errstate(invalid="ignore"):
        drift = ((dd[:, :, :-1] <= -1) & (dd[:, :, 1:] <= -1)) | (
            (dd[:, :, :-1] >= 1) & (dd[:, :, 1:] >= 1))
    flag[:, :, 1:-1] |= drift.any(axis=3)
    parts = [(s.kind, s.row, s.k, s.b, s.d, s.prior)]
    for sh in [x for r in range(1, reach + 1) for x in (-r, r)]:
        k = s.k[m] + sh
        kc = np.clip(k, 0, K)
        ok = (k >= 1) & (k < K) & (k - s.d[m] >= 0) & flag[s.kind[m], s.row[m], kc]
        parts.append((s.kind[m][ok], s.row[m][ok], k[ok], s.b[m][ok], s.d[m][ok],
                      np.zeros(ok.sum())))
    kd, row, k, b, d, c = (np.concatenate(x) for x in zip(*parts))
    return _merged(kd, row, k, b, d, c, s.source)


def _augment(s: Structure, loo_rms: np.ndarray, reach: int, K: int, factor: float,
             floor: float) -> tuple[Structure, int]:
    """Add, at (row, k) whose leave-one-out rms residual exceeds ``factor`` x the row's median
    (and ``floor`` mg/L), every (booster, delay + {-1, 0, 1}) pair the row carries at steps
    k - reach .. k + reach (prior 0). Returns the structure and the number of flagged steps."""
    R = loo_rms.shape[1]
    med = np.median(loo_rms[1:], axis=0)
    flag = (loo_rms > np.maximum(factor * med, floor)[None, :])
    flag[0] = False
    fk, fr = np.nonzero(flag)
    if fk.size == 0:
        return s, 0
    parts = [(s.k, s.row, s.b, s.d, s.prior)]
    # candidate pairs: every term of the row at k' in [k - reach, k + reach], moved to k
    order = np.lexsort((s.k, s.row))
    sk, sr, sb, sd = s.k[order], s.row[order], s.b[order], s.d[order]
    key = sr * (K + 1) + sk
    for r, k in zip(fr, fk):
        a = np.searchsorted(key, r * (K + 1) + max(k - reach, 0))
        z = np.searchsorted(key, r * (K + 1) + min(k + reach, K - 1), side="right")
        if z <= a:
            continue
        bb = np.repeat(sb[a:z], 3)
        dd = (sd[a:z][:, None] + np.array([-1, 0, 1])[None, :]).ravel()
        ok = (dd >= 1) & (k - dd >= 0)
        n = int(ok.sum())
        parts.append((np.full(n, k), np.full(n, r), bb[ok], dd[ok], np.zeros(n)))
    k, row, b, d, c = (np.concatenate(x) for x in zip(*parts))
    return _merged(np.zeros_like(k), row, k, b, d, c, s.source), int(fk.size)


def _select_widen(outs: Structure, eo, N: int, X: np.ndarray, active: np.ndarray,
                  Y: np.ndarray, usable: np.ndarray, kw: dict, widen: int, gain: float, K: int):
    """Per output row, keep the kernel's delays or widen them by +-``widen`` samples, whichever
    the data explain better. The path kernel's transit times can be off by a sample from
    EPANET's (Net3: long low-velocity mains, pump/tank switches inside a step); with excitation
    that changes every step, a term one sample off is uncorrelated with what arrives, is
    estimated ~0, and its share of the gain lands in the free term -- right only at the
    experiments' mean input level, biased by (missing gain) x (u - mean) elsewhere (Net3 at a
    constant 0.3 mg/L: up to 0.07 mg/L). A row takes the widened structure when its mean
    leave-one-out rms residual drops below ``gain`` x the unwidened one (more parameters that
    only fit noise do not pass: the benchmark keeps its structure). Returns (structure,
    estimate, widened rows)."""
    wide = _widen(outs, widen, K)
    ew = estimate(wide.k, wide.row, wide.b, wide.d, wide.prior, N, X, active, Y, usable, **kw)
    r0 = np.sqrt(np.mean(eo.loo_rms[1:] ** 2, axis=0))
    r1 = np.sqrt(np.mean(ew.loo_rms[1:] ** 2, axis=0))
    rows = np.nonzero(r1 < gain * r0)[0]
    if rows.size == 0:
        return outs, eo, []
    keep0, keep1 = ~np.isin(outs.row, rows), np.isin(wide.row, rows)
    s = Structure(*(np.concatenate([getattr(outs, a)[keep0], getattr(wide, a)[keep1]])
                    for a in ("k", "row", "b", "d", "prior", "kind")), outs.source)
    if kw.get("box", "scaled") == "lp":     # one LP over the blocks: estimate it again
        est = estimate(s.k, s.row, s.b, s.d, s.prior, N, X, active, Y, usable, **kw)
    else:       # each (row, step) is estimated on its own: take the rows from the two fits
        est = _rows_of(eo, keep0, ew, keep1, rows)
    return s, est, [int(r) for r in rows]


def _rows_of(eo: Estimate, keep0: np.ndarray, ew: Estimate, keep1: np.ndarray,
             rows: np.ndarray) -> Estimate:
    """The estimate of the terms ``keep0`` of ``eo``'s structure followed by the terms ``keep1``
    of ``ew``'s: output rows ``rows`` from ``ew``, the others from ``eo`` (what estimating the
    joined structure gives, since :func:`estimate` fits each (row, step) on its own)."""
    per_term = {f: np.concatenate([getattr(eo, f)[keep0], getattr(ew, f)[keep1]])
                for f in ("nominal", "lo", "hi", "ls")}
    per_step = {}
    for f in ("free", "free_lo", "free_hi", "free_ls", "n_used", "loo_rms"):
        a = getattr(eo, f).copy()
        a[:, rows] = getattr(ew, f)[:, rows]
        per_step[f] = a
    return Estimate(**per_term, **per_step)


def _refit_changed(old: Structure, eo: Estimate, new: Structure, fit, separable: bool = True
                   ) -> Estimate:
    """The estimate of ``new``, a structure that adds terms to ``old`` (estimated as ``eo``)
    at some (row, step) groups: only those groups are fitted again (``fit(structure)``, the
    estimator on the experiments); the others keep ``eo``'s values, which is what fitting all of
    ``new`` gives when each (row, step) is fitted on its own (``separable``; else all of
    ``new`` is fitted)."""
    K, R = eo.free.shape
    grp = lambda s: s.row.astype(np.int64) * K + s.k           # noqa: E731
    changed = np.bincount(grp(new), minlength=R * K) != np.bincount(grp(old), minlength=R * K)
    if not separable:
        return fit(new)
    if not changed.any():
        return eo
    sel = changed[grp(new)]
    es = fit(Structure(*(getattr(new, a)[sel] for a in ("k", "row", "b", "d", "prior", "kind")),
                       new.source))
    nb = int(max(old.b.max(initial=0), new.b.max(initial=0))) + 1
    nd = int(max(old.d.max(initial=0), new.d.max(initial=0))) + 1
    key = lambda s: (grp(s) * nb + s.b) * nd + s.d               # noqa: E731
    ko = key(old)
    o = np.argsort(ko, kind="stable")
    at = o[np.searchsorted(ko[o], key(new)[~sel])]              # unchanged terms in ``old``
    out = {}
    for f in ("nominal", "lo", "hi", "ls"):
        a = np.empty(new.k.size)
        a[~sel], a[sel] = getattr(eo, f)[at], getattr(es, f)
        out[f] = a
    cm = changed.reshape(R, K).T                                 # (K, R) like the step arrays
    for f in ("free", "free_lo", "free_hi", "free_ls", "n_used", "loo_rms"):
        out[f] = np.where(cm, getattr(es, f), getattr(eo, f))
    return Estimate(**out)


def _prune(s: Structure, thr: float) -> Structure:
    # keep every term of a (kind, row, k, b) whose total prior reaches thr (the widened
    # neighbours carry prior 0 and stay with their kernel term)
    key = ((s.kind * 10_000_000 + s.row) * 100_000 + s.k) * 1000 + s.b
    _u, inv = np.unique(key, return_inverse=True)
    tot = np.bincount(inv.ravel(), weights=s.prior)
    near = np.zeros(len(s.k), bool)
    # a widened term survives when its own-injection kernel term does
    key2 = ((s.kind * 10_000_000 + s.row) * 100_000 + (s.k - s.d)) * 1000 + s.b
    strong = s.prior >= thr
    near = np.isin(key2, key2[strong])
    m = near & (s.d >= 1) & (tot[inv.ravel()] > 0)
    m = (s.prior >= thr) & (s.d >= 1)
    return Structure(s.k[m], s.row[m], s.b[m], s.d[m], s.prior[m], s.kind[m], s.source)
