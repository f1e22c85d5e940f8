"""The RFMPC quadratic programme of one zone (thesis eqs. 4.10-4.11, 6.2-6.10, multi-output 6.3.6).

Condensed sparse formulation. At control step k0 (t = k0 * dt), with H prediction steps, Hc
control steps and move blocking m (nb = ceil(Hc / m) free moves per booster, the input held
after Hc), the decision vector is

    x = [ v (nb*Bz) | s (ns*Nz) | sa (ns*Na) ]

v: the zone's booster moves, block-major (v[blk*Bz + b]), mg/L. The prediction is
Y = G T v + f (Y[i*Nz + n] = y_n(k0+1+i); f = free response + past inputs + other zones'
planned inputs + bias); it is substituted into the cost instead of being a block of equality
rows, which made ADMM slow. With hourly blocking and short transport delays G T has a few
nonzeros per output row, so A stays sparse and P is only (nb*Bz)^2 dense plus a diagonal.
s >= 0: the largest violation of node n's tightened band within slack block sb
(``slack_blocking`` steps; exact L1/L-infinity penalty). sa >= 0: likewise for the SETPOINT
active-booster constraint u_b(k0+i) >= inflow_b(k0+1+i) + margin.

    min  (G T v + f - r)' W (G T v + f - r) + lam * sum (v_blk - v_blk-1)^2 (v_-1 = last input)
         + rho * sum(s) + rho_a * sum(sa) + rho2 * sum(s^2 + sa^2)
         (objective economic: W = 0 and c' v, the chlorine injected, instead of the tracking)
    s.t. G T v + S s >= lo + eps - f,   G T v - S s <= hi - eps - f   (soft, tightened band, on
                                        the band steps: every step up to ``band_full``, then
                                        every ``band_every`` steps)
         u_min <= v <= u_max,  s >= 0,  sa >= 0
         v_b - (Gi T v)_b + Sa sa >= fi_b + margin      (SETPOINT boosters of the zone)

P = 2 (G T)' W (G T) + 2 lam D'D (+ slack diagonal) and the G T values in A change from step
to step (time-varying model); the OSQP problem is set up once on the union of the patterns and
updated in place (``Px``, ``Ax``, ``q``, ``l``, ``u``), warm-started from the shifted previous
primal and dual solution. For blending and cooperation, :meth:`ZoneQP.step_data`
exposes the step's P, q, A, l, u on this fixed layout, and ``u_others`` lets a caller pass the
other boosters' planned trajectories.

Long because the QP's fixed layout (offsets, patterns) and its per-step update must be read
side by side: splitting them would split one data structure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from dwqc_cli.control.economic import block_cost
from dwqc_cli.control.prediction import PredictionTerms, block_starts
from dwqc_cli.control.zone import Zone, ZoneSettings, zone_settings  # noqa: F401 (re-exported)
from dwqc_cli.identify.model import StateModel
from dwqc_cli.solver import QPProblem, QPSolution

INF = np.inf
OFF_MG_L = 1e4
"""A band or active-booster row switched off for a step gets this bound (mg/L, far beyond any
value a row can take) instead of an infinite one: the row stays an inequality for OSQP, whose
rho vector, and so its factorisation, change only when a row's type does (switching rows
between finite and infinite bounds made it refactorise twice in most steps)."""


@dataclass
class ZoneSolution:
    """A zone QP's answer at one step: the input now (Bz,), the planned inputs over the horizon
    (H, Bz), the predicted outputs (H, Nz), the band slack (H, Nz), the active-constraint slack
    (H, Na), and the raw solver result."""

    u_now: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    slack: np.ndarray
    active_slack: np.ndarray
    qp: QPSolution

    def infeasible_nodes(self, tol: float = 1e-4) -> np.ndarray:
        """Local indices of nodes whose tightened band needed slack anywhere in the horizon."""
        return np.nonzero(self.slack.max(axis=0, initial=0.0) > tol)[0]


class _StepData(dict):
    """A step's QP data; ``P`` and ``A`` (scipy CSC on the fixed patterns) are built from
    ``Px``/``Ax`` only when asked for."""

    def __init__(self, P_pattern, A_pattern, items: dict):
        super().__init__(items)
        self._pats = {"P": (P_pattern, "Px"), "A": (A_pattern, "Ax")}

    def __missing__(self, key):
        if key in self._pats:
            pat, vk = self._pats[key]
            return pat.matrix(dict.__getitem__(self, vk))
        raise KeyError(key)

    def __contains__(self, key) -> bool:
        return key in self._pats or dict.__contains__(self, key)

    def get(self, key, default=None):
        return self[key] if key in self else default

    def keys(self):
        return list(dict.keys(self)) + [k for k in self._pats if not dict.__contains__(self, k)]


class ZoneQP:
    """One zone's RFMPC problem on one state model, set up once, updated each step
    (condensed sparse formulation, see the module docstring)."""

    def __init__(self, model: StateModel, zone: Zone, settings: ZoneSettings, name: str = ""):
        self.model, self.zone, self.s = model, zone, settings
        self.name = name or zone.name
        st = settings
        self.bz = np.array([model.boosters.index(b) for b in zone.boosters], dtype=np.int64)
        self.nz = np.array([model.nodes.index(n) for n in zone.nodes], dtype=np.int64)
        self.Bz, self.Nz, self.B = self.bz.size, self.nz.size, model.n_inputs
        H = self.H = int(st.horizon)
        Hc = min(int(st.control_horizon), H)
        m = max(1, int(st.move_blocking))
        self.bstart = block_starts(Hc, m, int(st.head_blocking), int(st.head_steps))
        self.nb = nb = self.bstart.size
        self.blk = np.searchsorted(self.bstart, np.arange(H), side="right") - 1
        self.m = m
        Bz, Nz = self.Bz, self.Nz
        # SETPOINT boosters of the zone that have an inflow model
        has_inflow = np.zeros(self.B, dtype=bool)
        if len(model.inflow_terms) or model.inflow_free is not None:
            has_inflow[np.unique(model.inflow_terms.row)] = True
            if model.inflow_free is not None:
                has_inflow |= np.abs(model.inflow_free).max(axis=0, initial=0.0) > 0
        act = [q for q, b in enumerate(self.bz)
               if st.active_constraints and model.booster_types[b] == "SETPOINT" and has_inflow[b]]
        self.act_local = np.array(act, dtype=np.int64)
        self.act_global = self.bz[self.act_local]
        Na = self.Na = self.act_local.size
        self.out = PredictionTerms(model.terms, self.nz, self.bz, self.B, H, self.blk, nb, st.prune)
        self.inf = (PredictionTerms(model.inflow_terms, self.act_global, self.bz, self.B, H, self.blk, nb,
                               st.prune)
                    if Na else None)
        self._u_min = np.broadcast_to(np.asarray(st.u_min if st.u_min is not None else 0.0, float), (Bz,)).copy()
        self._u_max = np.broadcast_to(np.asarray(st.u_max if st.u_max is not None else 1.0, float), (Bz,)).copy()
        self._u_nom = (np.broadcast_to(np.asarray(st.u_nominal, float), (Bz,)).copy()
                       if st.u_nominal is not None else (self._u_min + self._u_max) / 2)
        lo = np.broadcast_to(np.asarray(st.band_lo if st.band_lo is not None else 0.25, float), (Nz,))
        hi = np.broadcast_to(np.asarray(st.band_hi if st.band_hi is not None else 0.35, float), (Nz,))
        eps = np.broadcast_to(np.asarray(st.safety_zone if st.safety_zone is not None else 0.03, float), (Nz,))
        self.band_lo, self.band_hi = lo.copy(), hi.copy()
        self.lo_t, self.hi_t = lo + eps, hi - eps
        self.ref = np.broadcast_to(np.asarray(st.reference if st.reference is not None else (lo + hi) / 2, float), (Nz,)).copy()
        w = np.broadcast_to(np.asarray(st.node_weights if st.node_weights is not None else 1.0, float), (Nz,)).copy()
        self.w = w
        self._wrow = np.tile(w, H)
        # variable / row offsets
        sb = self.sblk_len = max(1, int(st.slack_blocking))
        self.ns = int(np.ceil(H / sb))
        self.sblk = np.arange(H) // sb
        # horizon steps that carry band rows: every step up to band_full, then every band_every
        full = H if st.band_full is None else int(st.band_full)
        every = max(1, int(st.band_every))
        tk = np.arange(H)
        self.tband = tk[(tk < full) | ((tk - full) % every == every - 1) | (tk == H - 1)]
        self.rband = (self.tband[:, None] * Nz + np.arange(Nz)[None, :]).reshape(-1)
        # horizon steps that carry SETPOINT active rows
        self.tact = self.tband if st.active_grid else tk
        nv, ny, na = nb * Bz, self.tband.size * Nz, self.tact.size * Na
        nsy, nsa = self.ns * Nz, self.ns * Na
        self.nv, self.ny, self.na = nv, ny, na
        self.iv, self.is_, self.ia = 0, nv, nv + nsy
        self.n = nv + nsy + nsa
        self.r_lo, self.r_hi = 0, ny
        self.r_v, self.r_s = 2 * ny, 2 * ny + nv
        self.r_act, self.r_sa = 2 * ny + nv + nsy, 2 * ny + nv + nsy + na
        self.mrows = 2 * ny + nv + nsy + na + nsa
        self._pads: dict = {}      # padded per-step arrays (see _horizon, plan_at)
        # the band rows admit the plan's EPANET level inside the safety zone while that run
        # describes the plant: until the first known fault (after it the tanks and pipes hold
        # the fault's water for hours; the controller sets this False then)
        self.plan_band = True
        self._build()
        self._last_sol: ZoneSolution | None = None
        self._same_step = False

    def resolve_same_step(self) -> None:
        """The next solve is another solve of the same control step (a cooperation sweep):
        warm-start it from the last solution as it is, not shifted by one step."""
        self._same_step = True

    # -- set-up -----------------------------------------------------------------------------
    def _blocks_D(self) -> sp.csr_matrix:
        """First difference over blocks per booster: (D v)[blk, b] = v[blk, b] - v[blk-1, b]."""
        nb, Bz = self.nb, self.Bz
        n = nb * Bz
        main = sp.identity(n, format="csr")
        off = sp.diags(np.ones(n - Bz), -Bz, shape=(n, n), format="csr") if nb > 1 else sp.csr_matrix((n, n))
        return (main - off).tocsr()

    def _slack_select(self, width: int) -> sp.csr_matrix:
        """(H*width x ns*width): row i*width + c -> slack sblk(i)*width + c."""
        H = self.H
        i = np.repeat(np.arange(H), width)
        c = np.tile(np.arange(width), H)
        return sp.csr_matrix((np.ones(H * width), (i * width + c, self.sblk[i] * width + c)),
                             shape=(H * width, self.ns * width))

    def _build(self) -> None:
        """The OSQP problem on its fixed layout (long because every block of rows and columns
        of the module docstring is laid out here, in order, next to its pattern)."""
        st, H, Nz, Bz, Na, nb = self.s, self.H, self.Nz, self.Bz, self.Na, self.nb
        nv, ny, na = nb * Bz, self.ny, self.na
        nsy, nsa = self.ns * Nz, self.ns * Na
        lam = float(st.du_weight)
        D = self._blocks_D()
        # P: dense upper triangle on v (tracking Hessian (GT)'W(GT) changes every step), diagonal
        # on the slacks; the move-penalty part is constant
        # + 2 u_weight I: the input reference term anchors boosters the band hardly needs
        # (weak or no effect on the zone's nodes), which otherwise drift on a flat cost
        self._Pv_const = (2.0 * lam * (D.T @ D)
                          + (2.0 * float(st.u_weight) + 1e-8) * sp.identity(nv)).toarray()
        iu, ju = np.triu_indices(nv)
        self._iu, self._ju = iu, ju
        Pv = sp.csc_matrix((np.ones(iu.size), (iu, ju)), shape=(nv, nv))
        Ps = sp.diags(np.full(nsy + nsa, 2.0 * st.slack_quadratic))
        Pfull = sp.block_diag([Pv, Ps], format="csc")
        # A: fixed pattern
        ob = self.out
        # band rows: the G T pattern restricted to the band steps
        rmap = -np.ones(H * Nz, dtype=np.int64)
        rmap[self.rband] = np.arange(ny)
        self._gsel = np.nonzero(rmap[ob.pattern_rows] >= 0)[0]
        grows = rmap[ob.pattern_rows[self._gsel]]
        gcols = ob.pattern_cols[self._gsel]
        G0 = sp.csr_matrix((np.ones(grows.size), (grows, gcols)), shape=(ny, nv))
        I_v = sp.identity(nv, format="csr")
        S = self._slack_select(Nz)[self.rband]
        Z = lambda r, c: sp.csr_matrix((r, c))  # noqa: E731
        blocks = [
            [G0, S, Z(ny, nsa)],
            [G0, -S, Z(ny, nsa)],
            [I_v, Z(nv, nsy), Z(nv, nsa)],
            [Z(nsy, nv), sp.identity(nsy), Z(nsy, nsa)],
        ]
        if Na:
            ib = self.inf
            # act row j*Na + a (horizon step i = tact[j]): v[blk(i), act_local] - (Gi T v)
            nt = self.tact.size
            i = np.repeat(self.tact, Na)
            a = np.tile(np.arange(Na), nt)
            E = sp.csr_matrix((np.ones(na), (np.arange(na), self.blk[i] * Bz + self.act_local[a])), shape=(na, nv))
            amap = -np.ones(H * Na, dtype=np.int64)
            amap[(self.tact[:, None] * Na + np.arange(Na)[None, :]).reshape(-1)] = np.arange(na)
            self._arow_sel = (self.tact[:, None] * Na + np.arange(Na)[None, :]).reshape(-1)
            self._gisel = np.nonzero(amap[ib.pattern_rows] >= 0)[0]
            girows = amap[ib.pattern_rows[self._gisel]]
            gicols = ib.pattern_cols[self._gisel]
            Gi0 = sp.csr_matrix((np.full(girows.size, 1e-3), (girows, gicols)), shape=(na, nv))
            Mact = (E + Gi0).tocsr()   # pattern union; values set per step
            blocks += [[Mact, Z(na, nsy), self._slack_select(Na)[self._arow_sel]],
                       [Z(nsa, nv), Z(nsa, nsy), sp.identity(nsa)]]
            self._E = E
        A = sp.bmat(blocks, format="csc")
        q0 = np.zeros(self.n)
        l0, u0 = self._bounds(np.zeros(H * Nz), np.zeros(H * Na), np.ones(H * Nz, dtype=bool),
                              np.ones(H, dtype=bool))
        self.qp = QPProblem.build(Pfull, q0, A, l0, u0, name=f"zone {self.name}", **(st.solver or {}))
        Pp = self.qp.P_pattern
        self._px_v = Pp.index(iu, ju)
        self._px_base = Pp.values(sp.triu(Pfull, format="csc"))
        self._px_base[self._px_v] = self._Pv_const[iu, ju]
        self.P = Pp.matrix(self._px_base)
        pat = self.qp.A_pattern
        # where the G blocks and the act block live in A's data
        self._ax_base = pat.values(A)
        self._ax_G = pat.index(grows + self.r_lo, gcols + self.iv)
        self._ax_G2 = pat.index(grows + self.r_hi, gcols + self.iv)
        if Na:
            ib = self.inf
            self._ax_Gi = pat.index(girows + self.r_act, gicols + self.iv)
            Ec = sp.coo_matrix(self._E)
            self._ax_E = pat.index(Ec.row + self.r_act, Ec.col + self.iv)
            self._ax_base[self._ax_Gi] = 0.0
            self._ax_base[self._ax_E] = 1.0
        # (GT)'W(GT) on the pattern: every pair of G T entries in one output row, c1 <= c2
        pr, pc = ob.pattern_rows, ob.pattern_cols
        o = np.lexsort((pc, pr))
        starts = np.searchsorted(pr[o], np.arange(H * Nz + 1))
        e1s, e2s = [], []
        lens = np.diff(starts)
        for L in np.unique(lens):
            if L == 0:
                continue
            rws = np.nonzero(lens == L)[0]
            a_, b_ = np.triu_indices(int(L))
            base = starts[rws][:, None]
            e1s.append(o[(base + a_[None, :]).reshape(-1)])
            e2s.append(o[(base + b_[None, :]).reshape(-1)])
        e1 = np.concatenate(e1s) if e1s else np.zeros(0, dtype=np.int64)
        e2 = np.concatenate(e2s) if e2s else np.zeros(0, dtype=np.int64)
        c1, c2 = pc[e1], pc[e2]
        lo_c, hi_c = np.minimum(c1, c2), np.maximum(c1, c2)
        self._pair_e1, self._pair_e2 = e1, e2
        self._pair_w = 2.0 * self._wrow[pr[e1]]
        self._pair_pos = Pp.index(lo_c, hi_c)
        # G T as CSR without a COO conversion per step
        oc = np.lexsort((pc, pr))
        self._gt_perm = oc
        self._gt_indices = pc[oc].astype(np.int32)
        self._gt_indptr = np.searchsorted(pr[oc], np.arange(H * Nz + 1)).astype(np.int32)
        # shift maps for warm starts (new index -> old index)
        self._shift_x, self._shift_y = self._shift_maps()

    def _shift_maps(self) -> tuple[np.ndarray, np.ndarray]:
        H, Nz, Bz, Na, nb, m = self.H, self.Nz, self.Bz, self.Na, self.nb, self.m

        def bmap(n_blocks: int, length: int, of: np.ndarray, width: int,
                 starts: np.ndarray | None = None) -> np.ndarray:
            starts = np.minimum((np.arange(n_blocks) * length if starts is None else starts) + 1, H - 1)
            old = of[starts]
            return (old[:, None] * width + np.arange(width)[None, :]).reshape(-1)

        def tmap(width: int) -> np.ndarray:
            i = np.minimum(np.arange(H) + 1, H - 1)
            return (i[:, None] * width + np.arange(width)[None, :]).reshape(-1)

        v_map = bmap(nb, m, self.blk, Bz, self.bstart)
        sy_map = bmap(self.ns, self.sblk_len, self.sblk, Nz)
        sa_map = bmap(self.ns, self.sblk_len, self.sblk, Na)
        # band rows: the row of the band step at or after t + 1 (same node)
        tb = self.tband
        nxt = tb[np.minimum(np.searchsorted(tb, np.minimum(tb + 1, H - 1)), tb.size - 1)]
        pos = np.searchsorted(tb, nxt)
        ym = (pos[:, None] * Nz + np.arange(Nz)[None, :]).reshape(-1)
        ta = self.tact
        nxa = ta[np.minimum(np.searchsorted(ta, np.minimum(ta + 1, H - 1)), ta.size - 1)]
        posa = np.searchsorted(ta, nxa)
        am = (posa[:, None] * Na + np.arange(Na)[None, :]).reshape(-1)
        x_map = np.concatenate([self.iv + v_map, self.is_ + sy_map, self.ia + sa_map])
        y_map = np.concatenate([self.r_lo + ym, self.r_hi + ym, self.r_v + v_map,
                                self.r_s + sy_map, self.r_act + am, self.r_sa + sa_map])
        return x_map.astype(np.int64), y_map.astype(np.int64)

    # -- per step ----------------------------------------------------------------------------
    def _GT(self, g: np.ndarray) -> sp.csr_matrix:
        return sp.csr_matrix((g[self._gt_perm], self._gt_indices, self._gt_indptr),
                             shape=(self.H * self.Nz, self.nv))

    def _cost(self, g: np.ndarray, f: np.ndarray, u_prev: np.ndarray, k0: int | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """(Px, q) of the condensed cost for prediction Y = GT v + f."""
        return self._Px_of(g), self._q_of(g, f, u_prev, k0)

    def _Px_of(self, g: np.ndarray) -> np.ndarray:
        return self._px_base + np.bincount(
            self._pair_pos, weights=self._pair_w * g[self._pair_e1] * g[self._pair_e2],
            minlength=self._px_base.size)

    def _consts(self) -> dict:
        """Step-independent vectors of the cost and bounds (tiles over the horizon, the fixed
        rows of l and u), built on first use."""
        c = getattr(self, "_cst", None)
        if c is not None:
            return c
        st, H, Na, nb = self.s, self.H, self.Na, self.nb
        nt = self.tband.size
        l = np.empty(self.mrows)
        u = np.empty(self.mrows)
        u[self.r_lo:self.r_hi] = INF
        l[self.r_hi:self.r_v] = -INF
        l[self.r_v:self.r_s] = np.tile(self._u_min, nb)
        u[self.r_v:self.r_s] = np.tile(self._u_max, nb)
        l[self.r_s:self.r_act] = 0.0
        u[self.r_s:self.r_act] = INF
        if Na:
            u[self.r_act:self.r_sa] = INF
            l[self.r_sa:] = 0.0
            u[self.r_sa:] = INF
        q = np.zeros(self.n)
        q[self.is_:self.ia] = st.slack_penalty
        q[self.ia:] = st.active_penalty
        c = self._cst = {"l": l, "u": u, "lo_t": np.tile(self.lo_t, nt), "hi_t": np.tile(self.hi_t, nt),
                         "ref": np.tile(self.ref, H), "q": q,
                         "unom": (2.0 * st.u_weight * np.tile(self._u_nom, self.nb)
                                  if st.u_weight else None)}
        return c

    def _q_of(self, g: np.ndarray, f: np.ndarray, u_prev: np.ndarray, k0: int | None = None
              ) -> np.ndarray:
        st, Bz = self.s, self.Bz
        c = self._consts()
        q = c["q"].copy()
        ob = self.out
        ref, unom = self.plan_at(k0) if k0 is not None else (None, None)
        e = 2.0 * self._wrow * (f - (c["ref"] if ref is None else ref.reshape(-1)))
        q[:self.nv] = np.bincount(ob.pattern_cols, weights=g * e[ob.pattern_rows], minlength=self.nv)
        q[self.iv:self.iv + Bz] -= 2.0 * st.du_weight * u_prev
        if st.u_weight:
            q[:self.nv] -= (c["unom"] if unom is None
                            else 2.0 * st.u_weight * unom.reshape(-1))
        return q

    def _plan_rows(self, k0: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The levels the band rows of y(k0+1..k0+H) admit because the plan reaches them
        (:attr:`ZoneSettings.plan_lo`, ``plan_hi``) on this zone's nodes, flat (H*Nz) each,
        mg/L (past the plan's end its last row holds); None without a plan."""
        st = self.s
        if st.plan_lo is None:
            return None
        pad = self._pads.get("plan_band")
        if pad is None:
            pad = self._pads["plan_band"] = tuple(
                np.concatenate([a, np.repeat(a[-1:], self.H + 1, axis=0)])
                for a in (st.plan_lo, st.plan_hi))
        r = min(k0 + 1, st.plan_lo.shape[0] - 1)
        return pad[0][r:r + self.H].reshape(-1), pad[1][r:r + self.H].reshape(-1)

    def plan_at(self, k0: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The feedforward plan over the horizon of step k0: (reference (H, Nz) for y(k0+1..
        k0+H), anchor (nb, Bz): the plan's mean over each move block), mg/L; (None, None)
        without a plan. Past the plan's end its last row holds."""
        st = self.s
        if st.u_plan is None or st.ref_plan is None:
            return None, None
        pp = self._pads.get("plan")
        if pp is None:
            H = self.H
            up = np.concatenate([st.u_plan, np.repeat(st.u_plan[-1:], H + 1, axis=0)])
            cs = np.concatenate([np.zeros((1, self.Bz)), np.cumsum(up, axis=0)])
            rp = np.concatenate([st.ref_plan, np.repeat(st.ref_plan[-1:], H + 1, axis=0)])
            ends = np.append(self.bstart[1:], H)
            pp = self._pads["plan"] = (cs, rp, ends, st.u_plan.shape[0], st.ref_plan.shape[0])
        cs, rp, ends, nu, ny = pp
        a = min(k0, nu - 1)
        unom = (cs[a + ends] - cs[a + self.bstart]) / (ends - self.bstart)[:, None]
        r = min(k0 + 1, ny - 1)
        return rp[r:r + self.H], unom

    def chlorine_q(self, k0: int, cache: dict | None = None) -> np.ndarray | None:
        """The economic objective's linear cost on the moves at step k0 (None: tracking):
        Q_b u_b per step, less Q_b x the predicted inflow of the zone's active SETPOINT
        boosters (their dose is u - inflow, so upstream moves that raise it are credited)
        when the step's inflow terms are given (``cache``: :meth:`_step_cache`)."""
        if self.s.chlorine_cost is None:
            return None
        q = block_cost(self.s.chlorine_cost, np.arange(self.Bz), k0, self.blk, self.nb)
        if self.Na and cache is not None and "inf" in cache:
            rows = np.clip(k0 + np.arange(self.H), 0, self.s.chlorine_cost.shape[0] - 1)
            w = self.s.chlorine_cost[rows][:, self.act_local].reshape(-1)       # (H*Na,)
            ib = self.inf
            q -= np.bincount(ib.pattern_cols, weights=cache["inf"]["g"] * w[ib.pattern_rows],
                             minlength=self.nv)
        return q

    def _bounds(self, f: np.ndarray, fi: np.ndarray, valid: np.ndarray, tvalid: np.ndarray,
                k0: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """l, u of every row; ``valid`` (H*Nz) output rows that keep their band, ``tvalid`` (H)
        horizon steps the model covers. With a plan, a band row whose step the plan's EPANET
        chlorine puts inside the safety zone admits that level (past the band only in the
        warm-up before the evaluation window)."""
        Na = self.Na
        c = self._consts()
        l = c["l"].copy()
        u = c["u"].copy()
        rb = self.rband
        vb, fb = valid[rb], f[rb]
        lo_t, hi_t = c["lo_t"], c["hi_t"]
        py = self._plan_rows(k0) if k0 is not None and self.plan_band else None
        if py is not None:
            lo_t = np.minimum(lo_t, py[0][rb])
            hi_t = np.maximum(hi_t, py[1][rb])
        l[self.r_lo:self.r_hi] = np.where(vb, lo_t - fb, -OFF_MG_L)
        u[self.r_hi:self.r_v] = np.where(vb, hi_t - fb, OFF_MG_L)
        if Na:
            arow = np.repeat(tvalid[self.tact], Na)
            l[self.r_act:self.r_sa] = np.where(arow, fi[self._arow_sel] + self.s.active_margin,
                                                -OFF_MG_L)
        return l, u

    def _outlet_cap(self, k0: int, fi: np.ndarray, gi: np.ndarray, u_prev: np.ndarray
                    ) -> np.ndarray:
        """The moves' upper bounds (nb*Bz, block-major, mg/L): ``u_max``, raised for a
        SETPOINT booster to its inflow predicted over the move block (+ the active margin)
        where that is higher: a set-point cannot lower what flows in, so there the outlet (the
        model's input) is the inflow and the active-booster rows must not force the boosters
        upstream down (docs/control.md). The inflow is predicted with the zone's boosters at
        the plan's values (feedforward), else at their last values; the set-point applied
        stays within ``u_max`` (:meth:`solve` clips it)."""
        nb, H, Na = self.nb, self.H, self.Na
        _, vref = self.plan_at(k0)
        vref = (np.tile(u_prev, nb) if vref is None else np.asarray(vref, float).reshape(-1))
        ib = self.inf
        inflow = fi + np.bincount(ib.pattern_rows, weights=gi * vref[ib.pattern_cols],
                                  minlength=H * Na)
        peak = np.maximum.reduceat(inflow.reshape(H, Na), self.bstart, axis=0)   # (nb, Na)
        cap = np.tile(self._u_max, (nb, 1))
        cap[:, self.act_local] = np.maximum(cap[:, self.act_local],
                                            peak + self.s.active_margin)
        return cap.reshape(-1)

    def prediction_terms(self, k0: int, u_past: np.ndarray, bias: np.ndarray | None = None,
                         u_others: np.ndarray | None = None, which: str = "nominal"
                         ) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
        """(G T (H*Nz x nb*Bz), f (H*Nz), valid (H,)) so that Y = G T v + f on this zone's
        nodes; ``bias`` (Nz,) is added to every step; ``which`` picks nominal/lo/hi terms."""
        ob = self.out
        vals = {"nominal": None, "lo": ob.lo, "hi": ob.hi}[which]
        g, known = ob.assemble(k0, u_past, u_others, vals)
        f = self._free(k0, which) + known
        if bias is not None:
            f = self._add_bias(f, bias)
        return self._GT(g), f, self._valid(k0)

    def _valid(self, k0: int) -> np.ndarray:
        return np.arange(k0 + 1, k0 + self.H + 1) <= self.model.n_steps - 1

    def _horizon(self, name: str, k0: int) -> np.ndarray:
        """Rows k0+1 .. k0+H of the model's per-step array ``name`` (free, free_lo, free_hi,
        inflow_free) on this zone's columns, the index clipped to the model's last step, flat;
        a slice of a copy padded once with H copies of the last row (no per-step gather)."""
        arr = self._pads.get(name)
        if arr is None:
            full = getattr(self.model, name)
            cols = self.act_global if name == "inflow_free" else self.nz
            z = np.ascontiguousarray(full[:, cols])
            arr = self._pads[name] = np.concatenate([z, np.repeat(z[-1:], self.H, axis=0)])
        s = min(k0 + 1, self.model.n_steps - 1)
        return arr[s:s + self.H].reshape(-1)

    def _free(self, k0: int, which: str = "nominal") -> np.ndarray:
        return self._horizon({"nominal": "free", "lo": "free_lo", "hi": "free_hi"}[which], k0)

    def _add_bias(self, f: np.ndarray, bias: np.ndarray) -> np.ndarray:
        """f (H*Nz) + the output bias: (Nz,) at every horizon step, or (H, Nz) per step (the
        washout after a repair, :meth:`dwqc_cli.control.estimation.OutputBias.at`)."""
        return (f.reshape(self.H, self.Nz) + bias).reshape(-1)

    def step_data(self, k0: int, u_past: np.ndarray, bias: np.ndarray | None = None,
                  u_others: np.ndarray | None = None) -> dict:
        """The QP of step k0 on the fixed layout: dict(P, Px, q, A, Ax, l, u, f, g,
        constrained) — P, A scipy CSC on the fixed patterns, Px/Ax their values in pattern
        order, f the prediction offset and g the G T values (Y = G T v + f), ``constrained``
        the output rows that keep their band. Used to add terms to one step's QP (the
        cooperation prices' linear cost)."""
        u_prev = u_past[-1, self.bz] if len(u_past) else self._u_min
        c = self._step_cache(k0, u_past)
        g, known = self.out.assemble(k0, u_past, u_others, prep=c["out"])
        f = c["free"] + known
        if bias is not None:
            f = self._add_bias(f, bias)
        tvalid, valid = c["tvalid"], c["valid"]
        fi = np.zeros(0)
        if self.Na:
            gi, known_i = self.inf.assemble(k0, u_past, u_others, prep=c["inf"])
            fi = c["ifree"] + known_i
        l, u = self._bounds(f, fi, valid, tvalid, k0)
        if self.Na:
            u[self.r_v:self.r_s] = self._outlet_cap(k0, fi, gi, u_prev)
        q = self._q_of(g, f, u_prev, k0)
        cq = self.chlorine_q(k0, c)
        if cq is not None:
            q[:self.nv] += cq
        return _StepData(self.qp.P_pattern, self.qp.A_pattern,
                         {"Px": c["Px"].copy(), "q": q, "Ax": c["Ax"].copy(), "l": l, "u": u,
                          "f": f, "g": g, "constrained": valid.copy()})

    def _step_cache(self, k0: int, u_past: np.ndarray) -> dict:
        """The parts of step k0's QP that do not depend on the planned inputs of other
        boosters nor on the bias (G T and inflow values, Ax, Px, free responses, valid rows),
        kept for the calls of the same step (cooperation iterations only change
        ``u_others``); recomputed when k0 or the applied inputs differ."""
        c = getattr(self, "_sc", None)
        if (c is not None and c["k0"] == k0 and c["u_past"].shape == u_past.shape
                and np.array_equal(c["u_past"], u_past)):
            return c
        ob = self.out
        prep = ob._prepare(k0, u_past, None)
        g = prep["g"]
        tvalid = self._valid(k0)
        # rows no decision can influence (transport delay at the head of the horizon) are fixed
        # by past inputs: their band rows are dropped (reported by the controller), the slack
        # would only measure the past
        infl = np.bincount(ob.pattern_rows, weights=np.abs(g), minlength=self.H * self.Nz) > 0
        valid = np.repeat(tvalid, self.Nz) & infl
        Ax = self._ax_base.copy()
        Ax[self._ax_G] = g[self._gsel]
        Ax[self._ax_G2] = g[self._gsel]
        c = {"k0": k0, "u_past": np.array(u_past, dtype=float, copy=True), "out": prep,
             "free": self._free(k0), "tvalid": tvalid, "valid": valid}
        if self.Na:
            pi = self.inf._prepare(k0, u_past, None)
            c["ifree"] = (self._horizon("inflow_free", k0)
                          if self.model.inflow_free is not None else 0.0)
            c["inf"] = pi
            Ax[self._ax_Gi] -= pi["g"][self._gisel]      # positions are unique
        c["Ax"] = Ax
        c["Px"] = self._Px_of(g)
        self._sc = c
        return c

    def solve(self, k0: int, u_past: np.ndarray, bias: np.ndarray | None = None,
              u_others: np.ndarray | None = None, data: dict | None = None) -> ZoneSolution:
        """Update the QP for step k0 and solve it, warm-started from the previous solution
        shifted by one step. ``u_past`` (k0, B): applied inputs of all boosters before k0
        (row -1 = last applied); ``bias`` (Nz,) or (H, Nz): output-disturbance estimate added
        to the prediction; ``u_others`` (H, B): planned inputs of all boosters from k0 (columns of
        this zone ignored; None = others hold their last value). ``data`` overrides the step's
        QP (same layout; e.g. a blend from :meth:`step_data`; a missing ``Px`` is derived from
        the G T values in ``Ax``, a missing ``f`` from the nominal prediction)."""
        d = data if data is not None else self.step_data(k0, u_past, bias, u_others)
        g = d["g"] if "g" in d else self.out.assemble(k0, u_past, u_others)[0]
        if "f" in d:
            f = d["f"]
        else:
            f = self._free(k0) + self.out.assemble(k0, u_past, u_others)[1]
            if bias is not None:
                f = self._add_bias(f, bias)
        Px = d["Px"] if "Px" in d else self._cost(g, f, u_past[-1, self.bz] if len(u_past)
                                                   else self._u_min, k0)[0]
        Ax = d["Ax"]
        pushed = getattr(self, "_pushed", None)
        if (pushed is not None and np.array_equal(pushed[0], Px) and np.array_equal(pushed[1], Ax)):
            # same matrices as the last update (iterations of one step only move q, l, u):
            # no matrix update, so OSQP keeps its KKT factorisation
            self.qp.update(q=d["q"], l=d["l"], u=d["u"])
        else:
            self.qp.update(q=d["q"], l=d["l"], u=d["u"], Ax=Ax, Px=Px)
            self._pushed = (np.array(Px, dtype=float, copy=True), np.array(Ax, dtype=float, copy=True))
        if self._last_sol is not None and not self._same_step:
            x0, y0 = self.qp.last_solution
            self.qp.warm_start(x0[self._shift_x], y0[self._shift_y])
        self._same_step = False
        sol = self.qp.solve()
        x = sol.x
        H, Nz, Bz, Na = self.H, self.Nz, self.Bz, self.Na
        vflat = x[self.iv:self.is_]
        v = vflat.reshape(self.nb, Bz)
        U = v[self.blk]
        ob = self.out
        Y = (np.bincount(ob.pattern_rows, weights=g * vflat[ob.pattern_cols], minlength=H * Nz)
             + f).reshape(H, Nz)
        s = np.maximum(x[self.is_:self.ia].reshape(self.ns, Nz), 0.0)[self.sblk]
        sa = (np.maximum(x[self.ia:].reshape(self.ns, Na), 0.0)[self.sblk] if Na
              else np.zeros((H, 0)))
        Uc = np.minimum(np.maximum(U, self._u_min), self._u_max)
        zs = ZoneSolution(u_now=Uc[0].copy(), U=Uc, Y=Y, slack=s,
                          active_slack=sa, qp=sol)
        self._last_sol = zs
        return zs

    def objective(self, sol: ZoneSolution, u_prev: np.ndarray) -> float:
        """Tracking + move cost of a solution (no slack terms), comparable across solvers."""
        e = sol.Y - self.ref[None, :]
        du = np.diff(np.vstack([u_prev[None, :], sol.U]), axis=0)
        return float((self.w[None, :] * e ** 2).sum() + self.s.du_weight * (du ** 2).sum())
