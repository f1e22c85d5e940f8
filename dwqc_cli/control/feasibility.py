"""Box approximations of the feasible and robustly feasible initial-output sets (thesis 4.2.1-4.2.3,
Algorithm 4.1), computed offline by LPs for every operational state and agent.

For our linear (impulse-response) models the "initial state" of the predictor is the output
offset d that the feedback adds to the free response over the horizon (d = y(k) - y_hat(k)).
At control time k, with the past inputs at their reference (initial) values, the feasible set is

    X_f(k) = { d : exists v, u_min <= v <= u_max, lo <= G T v + f + d <= hi over the horizon },

and the robustly feasible set X_Rf(k) the same with the band tightened by the safety zone
(Algorithm 4.1 step 2). The KKT formulation of the thesis reduces, for a linear model and box
constraints, to these linear feasibility problems. Their box approximation per node n is
[min d_n, max d_n] (two LPs, the other nodes' offsets at 0) — the projection of the set on each
node, as in eqs. 4.15-4.24. In absolute terms the box on the initial output is
y_ref(k) + [d_min, d_max], with y_ref(k) the model output at the reference inputs, which makes
boxes of different states comparable: two states' robustly feasible sets *intersect* at k when
their absolute boxes overlap at every node they share (issue 6 then may switch hard).

At run time the exact membership of the current initial output in the robustly feasible set is
the RFMPC QP itself (no band slack needed, see ``rfmpc``); :meth:`FeasibilitySets.check`
adds the box test of the current offset.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from dwqc_cli.control.zoneqp import Zone, _TermBlock
from dwqc_cli.identify.model import StateModel
from dwqc_cli.solver import solve_lp


D_CAP = 10.0      # mg/L, bound on the offset in the box LPs


def offset_boxes(model: StateModel, zone: Zone, k0: int, horizon: int, blocking: int,
                 u_ref: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, _cache: dict | None = None) -> np.ndarray:
    """(Nz, 2) [min d_n, max d_n] of output offsets for which some admissible input sequence of
    the zone keeps every zone node in [lo, hi] over ``horizon`` steps from k0 (NaN rows when
    even d = 0 cannot be made feasible for the other nodes). ``u_ref`` (B,): all boosters'
    inputs before k0 and other zones' inputs after it."""
    bz = np.array([model.boosters.index(b) for b in zone.boosters], dtype=np.int64)
    nz = np.array([model.nodes.index(n) for n in zone.nodes], dtype=np.int64)
    H = int(min(horizon, model.n_steps - 1 - k0))
    nb = int(np.ceil(H / blocking))
    blk = np.minimum(np.arange(H) // blocking, nb - 1)
    key = (H, blocking)
    if _cache is not None and key in _cache:
        tb = _cache[key]
    else:
        tb = _TermBlock(model.terms, nz, bz, model.n_inputs, H, blk, nb)
        if _cache is not None:
            _cache[key] = tb
    u_past = np.tile(u_ref, (max(k0, 1), 1))
    g, known = tb.assemble(k0, u_past, np.tile(u_ref, (H, 1)))
    Nz, Bz = nz.size, bz.size
    GT = sp.csr_matrix((g, (tb.pattern_rows, tb.pattern_cols)), shape=(H * Nz, nb * Bz))
    idx = np.clip(np.arange(k0 + 1, k0 + H + 1), 0, model.n_steps - 1)
    f = model.free[idx][:, nz].reshape(-1) + known
    out = np.full((Nz, 2), np.nan)
    # rows fixed by past inputs (transport delay at the head of the horizon) carry no condition
    # on the decision: left out, as in the QP
    keep = np.bincount(tb.pattern_rows, weights=np.abs(g), minlength=H * Nz) > 0
    GT = GT[keep]
    node_of_row = np.tile(np.arange(Nz), H)[keep]
    lo_r, hi_r = (np.tile(lo, H) - f)[keep], (np.tile(hi, H) - f)[keep]
    # d is boxed at +-D_CAP mg/L: a node with no row the decision influences in this horizon
    # (transport delay longer than what is left of the model) puts no condition on d, and
    # the LP would be unbounded; its box comes out as the whole [-D_CAP, D_CAP]
    bounds = [(a, b) for a, b in zip(np.tile(u_min, nb), np.tile(u_max, nb))] + [(-D_CAP, D_CAP)]
    for n in range(Nz):
        e = sp.csr_matrix((node_of_row == n).astype(float)[:, None])
        A = sp.vstack([sp.hstack([GT, e]), sp.hstack([-GT, -e])], format="csr")
        b = np.concatenate([hi_r, -lo_r])
        c = np.zeros(nb * Bz + 1)
        c[-1] = 1.0
        ok1, _, dmin = solve_lp(c, A, b, bounds)
        if not ok1:
            continue
        ok2, _, dmax = solve_lp(-c, A, b, bounds)
        out[n] = (dmin, -dmax) if ok2 else (dmin, np.nan)
    return out


@dataclass
class FeasibilitySets:
    """Boxes per state, agent and grid time: ``boxes[state][agent]`` = dict(times_s, k,
    y_ref (T, Nz), feasible (T, Nz, 2), robust (T, Nz, 2)) — offsets d in mg/L."""

    dt: float
    every_steps: int
    boxes: dict = field(default_factory=dict)
    nodes: dict = field(default_factory=dict)
    state: str = "normal"
    wall_s: float = 0.0

    @staticmethod
    def compute(scenario, models: dict[str, StateModel], zones: list[Zone], ctrl, c,
                cache_dir: "str | None" = None) -> "FeasibilitySets":
        """Boxes for every state and zone (LPs). With ``cache_dir`` the result is kept on disk
        under a key of everything it depends on (models, zones, bounds, bands, grid), so a
        re-run of an unchanged set-up loads it instead of solving the LPs again."""
        import time
        t0 = time.perf_counter()
        dt = float(scenario.time.control_step)
        every = max(1, int(round(c.feasibility_every / dt)))
        Hf = max(1, int(round(min(c.feasibility_horizon, c.prediction_horizon) / dt)))
        dur = float(scenario.time.duration or (ctrl.model.n_steps - 1) * dt)
        K = int(round(dur / dt))
        bmap = {b.node: b for b in scenario.boosters}
        path = None
        if cache_dir is not None:
            import hashlib
            import pickle
            from pathlib import Path
            h = hashlib.sha256(b"feasibility-v1")
            for st_name, mdl in sorted(models.items()):
                h.update(st_name.encode())
                for arr in (mdl.terms.k, mdl.terms.row, mdl.terms.b, mdl.terms.d, mdl.terms.nominal,
                            mdl.free):
                    h.update(np.ascontiguousarray(arr).tobytes())
                h.update(repr((mdl.boosters, mdl.nodes)).encode())
            for z in zones:
                h.update(repr((z, [(bmap[b].u_min, bmap[b].u_max) for b in z.boosters],
                               [(scenario.band_of(n).low, scenario.band_of(n).high,
                                 ctrl.safety_zone.get(n, 0.0)) for n in z.nodes])).encode())
            h.update(repr((dt, every, Hf, K, np.round(ctrl.u_init_model, 9).tolist())).encode())
            path = Path(cache_dir) / (h.hexdigest()[:24] + ".pkl")
            if path.is_file():
                try:
                    fs = pickle.loads(path.read_bytes())
                    fs.wall_s = time.perf_counter() - t0
                    return fs
                except Exception:  # noqa: BLE001 - a broken cache entry is recomputed
                    pass
        fs = FeasibilitySets(dt=dt, every_steps=every)
        for state, model in models.items():
            fs.boxes[state] = {}
            u_ref = np.zeros(model.n_inputs)
            for b, v in zip(scenario.booster_ids, ctrl.u_init_model[ctrl.to_scenario]):
                if b in model.boosters:
                    u_ref[model.boosters.index(b)] = v
            for z in zones:
                if any(b not in model.boosters for b in z.boosters) or \
                        any(n not in model.nodes for n in z.nodes):
                    continue
                lo = np.array([scenario.band_of(n).low for n in z.nodes])
                hi = np.array([scenario.band_of(n).high for n in z.nodes])
                eps = np.array([ctrl.safety_zone.get(n, 0.03) for n in z.nodes])
                umin = np.array([bmap[b].u_min for b in z.boosters])
                umax = np.array([bmap[b].u_max for b in z.boosters])
                ks = np.arange(0, min(K, model.n_steps - 2) + 1, every)
                feas = np.full((ks.size, len(z.nodes), 2), np.nan)
                rob = np.full_like(feas, np.nan)
                yref = np.zeros((ks.size, len(z.nodes)))
                nz = [model.nodes.index(n) for n in z.nodes]
                tb_all = _TermBlock(model.terms, np.array(nz), np.zeros(0, dtype=np.int64),
                                    model.n_inputs, 1, np.zeros(1, dtype=np.int64), 1)
                tbc: dict = {}
                for t, k in enumerate(ks):
                    feas[t] = offset_boxes(model, z, int(k), Hf, 12, u_ref, umin, umax, lo, hi,
                                           _cache=tbc)
                    rob[t] = offset_boxes(model, z, int(k), Hf, 12, u_ref, umin, umax, lo + eps,
                                          hi - eps, _cache=tbc)
                    yref[t] = model.free[k][nz] + tb_all.one_step(int(k), np.tile(u_ref, (max(int(k), 1), 1)))
                fs.boxes[state][z.name] = {"k": ks, "times_s": ks * dt, "y_ref": yref,
                                           "feasible": feas, "robust": rob}
                fs.nodes[z.name] = list(z.nodes)
        fs.wall_s = time.perf_counter() - t0
        if path is not None:
            try:
                from dwqc_cli.results.rundir import atomic_write_bytes
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(path, pickle.dumps(fs))
            except OSError:
                pass
        return fs

    def _at(self, state: str, agent: str, k0: int) -> int | None:
        b = self.boxes.get(state, {}).get(agent)
        if b is None or not len(b["k"]):
            return None
        return int(np.clip(np.searchsorted(b["k"], k0, side="right") - 1, 0, len(b["k"]) - 1))

    def check(self, agent: str, k0: int, offset: np.ndarray, state: str | None = None) -> dict:
        """Box membership of the current output offset (bias) at step k0 (nearest earlier grid
        time): {'in_feasible_box', 'in_robust_box'}."""
        st = state or self.state
        t = self._at(st, agent, k0)
        if t is None:
            return {"in_feasible_box": None, "in_robust_box": None}
        b = self.boxes[st][agent]
        res = {}
        for key, name in (("feasible", "in_feasible_box"), ("robust", "in_robust_box")):
            box = b[key][t]
            res[name] = bool(np.all((offset >= box[:, 0] - 1e-9) & (offset <= box[:, 1] + 1e-9)))
        return res

    def intersect(self, state_a: str, state_b: str, agent: str, k0: int) -> bool | None:
        """Do the robustly feasible boxes of two states intersect at k0 (absolute initial
        outputs, every node of the agent)? None when either is unknown."""
        ta, tb = self._at(state_a, agent, k0), self._at(state_b, agent, k0)
        if ta is None or tb is None:
            return None
        A, B = self.boxes[state_a][agent], self.boxes[state_b][agent]
        la = A["y_ref"][ta] + A["robust"][ta][:, 0]
        ha = A["y_ref"][ta] + A["robust"][ta][:, 1]
        lb = B["y_ref"][tb] + B["robust"][tb][:, 0]
        hb = B["y_ref"][tb] + B["robust"][tb][:, 1]
        if np.any(np.isnan(la) | np.isnan(lb) | np.isnan(ha) | np.isnan(hb)):
            return False
        return bool(np.all(np.maximum(la, lb) <= np.minimum(ha, hb)))

    def to_json(self) -> dict:
        def arr(a):
            return np.where(np.isnan(a), None, np.round(a, 6)).tolist()

        doc = {"offset_definition": "d = y(k) - y_ref(k); boxes are [min d, max d] per node",
               "every_s": self.every_steps * self.dt, "wall_s": self.wall_s, "states": {}}
        for st, agents in self.boxes.items():
            doc["states"][st] = {}
            for ag, b in agents.items():
                doc["states"][st][ag] = {"nodes": self.nodes[ag], "times_s": b["times_s"].tolist(),
                                         "y_ref": arr(b["y_ref"]), "feasible": arr(b["feasible"]),
                                         "robust": arr(b["robust"])}
        states = list(self.boxes)
        inter = {}
        for i, a in enumerate(states):
            for bst in states[i + 1:]:
                for ag in self.boxes[a]:
                    if ag in self.boxes[bst]:
                        ks = self.boxes[a][ag]["k"]
                        inter[f"{a}|{bst}|{ag}"] = [self.intersect(a, bst, ag, int(k)) for k in ks]
        doc["robust_sets_intersect"] = inter
        return doc
