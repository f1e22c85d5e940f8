"""Per-pipe Lagrangian transport on the tracking grid: for every link and tracking time t_j, the
water leaving the link at t_j — which node it entered from, when, and how much of its chlorine
survived first-order bulk + wall decay on the way.

Volume coordinates make this exact for piecewise-constant flows: with W(t) = int_0^t Q ds the
cumulative volume through a link (+ from start to end node) and V its volume, a parcel leaving the
end node at t (Q > 0) entered at the latest s < t where W(s) leaves the band (W(t) - V, W(t)):
through the start node if W(s) = W(t) - V, back through the end node (flow reversal) if
W(s) = W(t). Mirror for Q < 0. For a link whose flow never changes sign W is monotone and the
search is a plain ``searchsorted``; otherwise it is a vectorised binary lifting over a sparse
table of W's running min/max, so loops and reversals cost nothing special (no path
enumeration). Runs of hydraulic steps whose flows agree to 1e-6 of each link's largest flow
(EPANET re-solving an unchanged network at every control-aligned step) are merged first.
Memory: a few (levels x links) arrays (int32 node indices, float64 times and survival).

Units: the network's own (US: ft, ft^3, s; SI: m, m^3, s). Decay rates are 1/s, positive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dwqc_cli.config.models import Quality
from dwqc_cli.hydraulics import OperationalState
from dwqc_cli.plant import Network

# flow unit -> (ft^3/s for US units, m^3/s for SI)
_FLOW_TO_VOL_S = {"CFS": 1.0, "GPM": 1.0 / 448.831, "MGD": 1.547229, "IMGD": 1.858145,
                  "AFD": 0.504167, "LPS": 1e-3, "LPM": 1.0 / 60000, "MLD": 1.0 / 86.4,
                  "CMH": 1.0 / 3600, "CMD": 1.0 / 86400}
_FT2 = 0.09290304
VISCOSITY_WATER_FT2_S = 1.1e-5     # EPANET's reference kinematic viscosity (20 C)
DIFFUSIVITY_CL_FT2_S = 1.3e-8      # EPANET's reference molecular diffusivity (chlorine)
LITRES_PER_VOLUME = {True: 1000.0, False: 28.316847}   # si -> L per m^3, else L per ft^3


def flow_factor(network: Network) -> float:
    """Factor from the network's flow units to volume units per second (ft^3/s or m^3/s)."""
    return _FLOW_TO_VOL_S[network.flow_units]


def diameters(network: Network) -> np.ndarray:
    """Link diameters in length units (ft or m)."""
    return network.diameter / (1000.0 if network.si else 12.0)


def link_volumes(network: Network) -> np.ndarray:
    """Pipe volumes (ft^3 or m^3); pumps and valves 0 (EPANET gives them no volume)."""
    d = diameters(network)
    v = np.pi / 4 * d * d * network.length
    return np.where(network.pipe_mask, v, 0.0)


def reaction_coefficients(network: Network, quality: Quality | None) -> tuple[np.ndarray,
                                                                              np.ndarray,
                                                                              dict[str, float]]:
    """(kbulk 1/day, kwall length/day, tank kbulk 1/day) with a scenario's ``quality`` applied;
    EPANET's sign convention (negative = decay)."""
    kb = network.kbulk.copy()
    kw = network.kwall.copy()
    tanks = dict(network.tank_bulk)
    if quality is not None:
        pipes = network.pipe_mask
        if quality.bulk_coeff is not None:
            kb[pipes] = quality.bulk_coeff
        if quality.wall_coeff is not None:
            kw[pipes] = quality.wall_coeff
        tk = quality.tank_bulk_coeff if quality.tank_bulk_coeff is not None else quality.bulk_coeff
        if tk is not None:
            tanks = {k: tk for k in tanks}
    return kb, kw, tanks


def decay_rates(network: Network, velocity: np.ndarray, quality: Quality | None = None
                ) -> np.ndarray:
    """First-order decay rate (1/s, >= 0) per hydraulic step and link, as EPANET computes it:
    -(kb + 4 kw kf / (d (kf + |kw|))), kf = Sh D / d the mass-transfer coefficient with
    Sh = 0.0149 Re^0.88 Sc^(1/3) (Re >= 2300), 3.65 + 0.0668 y / (1 + 0.04 y^(2/3)),
    y = (d/L) Re Sc (laminar), 2 (Re < 1). ``velocity`` (T, L) in length units/s."""
    kb, kw, _ = reaction_coefficients(network, quality)
    d = diameters(network)
    conv = 1.0 if not network.si else _FT2
    nu = network.viscosity * VISCOSITY_WATER_FT2_S * conv
    diff = network.diffusivity * DIFFUSIVITY_CL_FT2_S * conv
    kb_s = kb / 86400.0
    kw_s = kw / 86400.0
    pipes = network.pipe_mask & (d > 0)
    dd = np.where(pipes, d, 1.0)
    length = np.where(pipes & (network.length > 0), network.length, 1.0)
    if diff <= 0 or network.diffusivity == 0:
        wall = np.broadcast_to(kw_s * 4.0 / dd, velocity.shape)
    else:
        sc = nu / diff
        re = np.abs(velocity) * dd / nu
        y = dd / length * re * sc
        sh = np.where(re < 1.0, 2.0,
                      np.where(re >= 2300.0, 0.0149 * np.power(np.maximum(re, 1.0), 0.88) * sc ** 0.333,
                               3.65 + 0.0668 * y / (1.0 + 0.04 * np.power(y, 0.667))))
        kf = sh * diff / dd
        with np.errstate(invalid="ignore", divide="ignore"):
            wall = np.where(kw_s != 0, 4.0 / dd * kw_s * kf / (kf + np.abs(kw_s)), 0.0)
    rate = -(kb_s + wall)
    rate = np.where(pipes, rate, 0.0)
    return np.maximum(rate, 0.0)


@dataclass(frozen=True, eq=False)
class Transport:
    """Link transport on the tracking grid t_j = j * tau, j = 0..J (arrays (J+1, L)).

    ``flow``: left-limit flow at t_j (flow units, + start->end; 0 for closed/isolated links);
    ``exit``: node the water leaves the link into (-1 no flow); ``src``: node it entered from
    (-1: water already in the link at t=0); ``entry_s``: when it entered (s); ``survive``:
    fraction of its chlorine left (bulk + wall decay)."""

    tau_s: float
    times: np.ndarray
    flow: np.ndarray
    exit: np.ndarray
    src: np.ndarray
    entry_s: np.ndarray
    survive: np.ndarray
    demand: np.ndarray       # (J+1, N) left-limit node demand (flow units)
    tank_volume: np.ndarray  # (J+1, N) volume units (NaN non-tanks)

    @property
    def transit_s(self) -> np.ndarray:
        return self.times[:, None] - self.entry_s


def _sparse_tables(w: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Running min/max of w (P, L) over windows [i - 2^k + 1, i] (clipped at 0)."""
    mins, maxs = [w], [w]
    k = 1
    while k < w.shape[0]:
        a, b = mins[-1], maxs[-1]
        mn = a.copy()
        mx = b.copy()
        mn[k:] = np.minimum(a[k:], a[:-k])
        mx[k:] = np.maximum(b[k:], b[:-k])
        mins.append(mn)
        maxs.append(mx)
        k *= 2
    return mins, maxs


def _merge_steps(t_h: np.ndarray, q: np.ndarray, demand: np.ndarray, tank_v: np.ndarray,
                 rtol: float = 1e-6) -> np.ndarray:
    """Indices of the hydraulic steps that start a run of steps with the same flows, demands
    and (constant) tank volumes, to ``rtol`` of each link's largest flow — EPANET re-solves an
    unchanged network at every control-aligned step; merging those runs shortens the time axis
    of the transit search and changes flows by at most that solver noise."""
    if q.shape[0] <= 1:
        return np.arange(q.shape[0])
    scale = np.abs(q).max(axis=0) + 1e-12
    same = np.all(np.abs(q[1:] - q[:-1]) <= rtol * scale, axis=1)
    dscale = np.abs(demand).max(axis=0) + 1e-12
    same &= np.all(np.abs(demand[1:] - demand[:-1]) <= rtol * dscale, axis=1)
    tv = np.nan_to_num(tank_v)
    same &= np.all(tv[1:] == tv[:-1], axis=1)
    return np.concatenate([[0], np.nonzero(~same)[0] + 1])


def link_transport(network: Network, state: OperationalState, tau_s: float, horizon_s: float,
                   quality: Quality | None = None, chunk: int = 2048,
                   links: np.ndarray | None = None) -> Transport:
    """Transport of every link on the grid j * tau_s, 0 <= j * tau_s <= horizon_s.

    Runs of hydraulic steps with identical flows are merged first (exact); the transit search
    then works link-chunk by link-chunk so temporaries stay (levels x chunk). ``links``
    (n_links,) bool: search the transit of these links only; the others keep their flows and
    exit nodes (every node's inflow stays whole) but no source (``src`` -1, ``survive`` 0).
    Long because the chunk loop's arrays (entry times, decay, exit levels) are built and
    consumed together."""
    rec = state.record
    q_all = rec.flow * (rec.status > 0)
    if state.isolated is not None:
        iso = state.isolated
        a, b = network.link_nodes[:, 0], network.link_nodes[:, 1]
        q_all = np.where(iso[:, a] | iso[:, b], 0.0, q_all)
    keep_steps = _merge_steps(rec.times, q_all, rec.demand, rec.tank_volume)
    t_end = rec.times[-1] + rec.durations[-1]
    t_h = np.append(rec.times[keep_steps], t_end)                   # breakpoints (T+1,)
    big_t = keep_steps.size
    q = q_all[keep_steps]
    durs = np.diff(t_h)
    qv = q * flow_factor(network)                                    # volume/s
    area = np.pi / 4 * diameters(network) ** 2
    vel = np.where(area > 0, np.abs(qv) / np.where(area > 0, area, 1.0), 0.0)
    lam = decay_rates(network, vel, quality if quality is not None else state.quality)
    dur = durs[:, None]
    cw = np.vstack([np.zeros((1, q.shape[1])), np.cumsum(qv * dur, axis=0)])   # (T+1, L)
    ck = np.vstack([np.zeros((1, q.shape[1])), np.cumsum(lam * dur, axis=0)])
    n_lev = int(round(horizon_s / tau_s))
    times = np.arange(n_lev + 1) * tau_s
    seg = np.clip(np.searchsorted(t_h, times, side="left") - 1, 0, big_t - 1)   # left limit
    frac = (times - t_h[seg])[:, None]
    q_j = q[seg]                       # (J+1, L)
    vol = link_volumes(network)
    n_links = q.shape[1]
    src = np.full((n_lev + 1, n_links), -1, dtype=np.int32)
    entry = np.full((n_lev + 1, n_links), np.nan)
    survive = np.zeros((n_lev + 1, n_links))
    start, end = network.link_nodes[:, 0], network.link_nodes[:, 1]
    exit_ = np.where(q_j > 0, end[None, :], np.where(q_j < 0, start[None, :], -1)).astype(np.int32)
    exit_[0] = -1
    # links whose flow never changes sign have a monotone W: the search is a searchsorted
    up_all = np.all(q >= 0, axis=0)
    mono = up_all | np.all(q <= 0, axis=0)
    sub = None if links is None else np.flatnonzero(links)
    n_sub = n_links if sub is None else sub.size
    for c0 in range(0, n_sub, chunk):
        sl = slice(c0, min(n_links, c0 + chunk)) if sub is None else sub[c0:c0 + chunk]
        lk = np.arange(n_links)[sl]
        wv = cw[:, sl]
        qs = q_j[:, sl]
        qvs = qv[:, sl]
        wt = cw[:, sl][seg] + qvs[seg] * frac
        v = vol[sl][None, :]
        lo = np.where(qs > 0, wt - v, wt)
        hi = np.where(qs > 0, wt, wt + v)
        del wt
        cols = np.broadcast_to(np.arange(lk.size)[None, :], qs.shape)
        pos = np.broadcast_to(seg[:, None], qs.shape).copy()
        for c in np.flatnonzero(mono[sl]):
            if up_all[lk[c]]:
                pc = np.searchsorted(wv[:, c], lo[:, c], side="right") - 1
            else:
                pc = np.searchsorted(-wv[:, c], -hi[:, c], side="right") - 1
            pos[:, c] = np.minimum(pc, seg)
        nm = np.flatnonzero(~mono[sl])
        if nm.size:
            # general case (reversals): binary lifting over running min/max of W
            mins, maxs = _sparse_tables(np.ascontiguousarray(wv[:, nm]))
            lo_n, hi_n = lo[:, nm], hi[:, nm]
            cn = np.broadcast_to(np.arange(nm.size)[None, :], (qs.shape[0], nm.size))
            pn = np.broadcast_to(seg[:, None], cn.shape).copy()
            for kk in range(len(mins) - 1, -1, -1):
                step = 1 << kk
                ok = pn - step + 1 >= 0
                p = np.maximum(pn, 0)
                inside = ok & (mins[kk][p, cn] > lo_n) & (maxs[kk][p, cn] < hi_n)
                pn = np.where(inside, pn - step, pn)
            pos[:, nm] = pn
        # after the loop pos is the last breakpoint <= seg outside (lo, hi), or -1 if none
        found = (pos >= 0) & (qs != 0)
        p = np.maximum(pos, 0)
        w_p = wv[p, cols]
        lower = w_p <= lo
        target = np.where(lower, lo, hi)
        del lo, hi
        qp = qvs[p, cols]
        with np.errstate(invalid="ignore", divide="ignore"):
            s = t_h[p] + np.where(qp != 0, (target - w_p) / qp, 0.0)
        # zero-volume links (pumps, valves): instantaneous
        zero = (v == 0) & (qs != 0)
        s = np.where(zero, times[:, None], s)
        found = found | zero
        lower = np.where(zero, qs > 0, lower)
        s = np.clip(s, 0.0, times[:, None])
        node = np.where(lower, start[sl][None, :], end[sl][None, :])
        src[:, sl] = np.where(found, node, -1)
        entry[:, sl] = np.where(found, s, np.nan)
        # decay: K(t) - K(s), K piecewise linear on the breakpoints
        lams = lam[:, sl]
        cks = ck[:, sl]
        k_t = cks[seg] + lams[seg] * frac
        s0 = np.nan_to_num(s)
        sidx = np.clip(np.searchsorted(t_h, s0, side="right") - 1, 0, big_t - 1)
        k_s = cks[sidx, cols] + lams[sidx, cols] * (s0 - t_h[sidx])
        survive[:, sl] = np.where(found, np.exp(-(k_t - k_s)), 0.0)
    src[0] = -1
    demand = rec.demand[keep_steps][seg]
    tv = rec.tank_volume[keep_steps]
    if np.isfinite(tv).any():
        # volumes are reported at step starts; interpolate linearly inside steps
        nxt = np.minimum(seg + 1, big_t - 1)
        w = np.clip(frac[:, 0] / np.maximum(durs[seg], 1e-9), 0.0, 1.0)[:, None]
        tank_v = tv[seg] * (1 - w) + tv[nxt] * w
    else:
        tank_v = np.full((n_lev + 1, network.n_nodes), np.nan)
    return Transport(tau_s=tau_s, times=times, flow=q_j, exit=exit_, src=src, entry_s=entry,
                     survive=survive, demand=demand, tank_volume=tank_v)
