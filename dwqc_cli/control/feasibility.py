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
their absolute boxes overlap at every node they share (``switching: auto`` then switches hard,
:func:`sets_intersect`). The boxes' inputs are blocked as the controller blocks its moves
(its QP's block starts, the finer head included).

At run time the exact membership of the current initial output in the robustly feasible set is
the RFMPC QP itself (no band slack needed, see ``rfmpc``); :meth:`FeasibilitySets.check`
adds the box test of the current offset.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from dwqc_cli.control.prediction import PredictionTerms
from dwqc_cli.control.zone import Zone
from dwqc_cli.errors import SolverError
from dwqc_cli.io.jsonsafe import strict_json
from dwqc_cli.io.cache import discard, make_key, open_entry, put_entry
from dwqc_cli.identify.model import StateModel
from dwqc_cli.solver import LinearProgram


D_CAP = 10.0      # mg/L, bound on the offset in the box LPs


def offset_boxes(model: StateModel, zone: Zone, k0: int, horizon: int, starts: np.ndarray,
                 u_ref: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, _cache: dict | None = None) -> np.ndarray:
    """(Nz, 2) [min d_n, max d_n] of output offsets for which some admissible input sequence of
    the zone keeps every zone node in [lo, hi] over ``horizon`` steps from k0 (NaN rows when
    even d = 0 cannot be made feasible for the other nodes). ``u_ref`` (B,): all boosters'
    inputs before k0 and other zones' inputs after it; ``starts``: the first horizon step of
    each free move (the controller's blocking, :func:`dwqc_cli.control.prediction.block_starts`)."""
    bz = np.array([model.boosters.index(b) for b in zone.boosters], dtype=np.int64)
    nz = np.array([model.nodes.index(n) for n in zone.nodes], dtype=np.int64)
    H = int(min(horizon, model.n_steps - 1 - k0))
    st = np.asarray(starts, dtype=np.int64)
    st = st[st < H] if np.any(st < H) else np.zeros(1, dtype=np.int64)
    nb = int(st.size)
    blk = np.searchsorted(st, np.arange(H), side="right") - 1
    key = (H, tuple(st.tolist()))
    if _cache is not None and key in _cache:
        tb = _cache[key]
    else:
        tb = PredictionTerms(model.terms, nz, bz, model.n_inputs, H, blk, nb)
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
    # one LP for every node: columns v | d_1 .. d_Nz, ranged rows lo - f <= G T v + d_n <= hi - f;
    # node n's box frees d_n (the others held at 0) and minimises, then maximises it, each
    # solve hot-started from the last (only costs and column bounds change)
    nv = nb * Bz
    E = sp.csr_matrix((np.ones(node_of_row.size), (np.arange(node_of_row.size), node_of_row)),
                      shape=(node_of_row.size, Nz))
    lb = np.concatenate([np.tile(u_min, nb), np.zeros(Nz)])
    ub = np.concatenate([np.tile(u_max, nb), np.zeros(Nz)])
    prog = LinearProgram(np.zeros(nv + Nz), sp.hstack([GT, E], format="csc"), lo_r, hi_r, lb, ub)
    for n in range(Nz):
        lb_n, ub_n, c = lb.copy(), ub.copy(), np.zeros(nv + Nz)
        lb_n[nv + n], ub_n[nv + n], c[nv + n] = -D_CAP, D_CAP, 1.0
        prog.set_col_bounds(lb_n, ub_n)
        prog.set_cost(c)
        ok1, _, dmin = prog.solve()
        if not ok1:
            continue
        prog.set_cost(-c)
        ok2, _, dmax = prog.solve()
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
    def compute(scenario, models: dict[str, StateModel], zones: list[Zone], starts: dict,
                u_init: np.ndarray, safety_zone: dict, c, cache_dir: "str | None" = None
                ) -> "FeasibilitySets":
        """Boxes for every state and zone (LPs). ``starts``: zone name -> the block starts of
        its controller's moves; ``u_init`` (scenario booster order): the reference inputs;
        ``safety_zone``: mg/L per node as resolved. With ``cache_dir`` the result is kept on
        disk (verified arrays, no code) under a key of everything it depends on, so a re-run
        of an unchanged set-up loads it instead of solving the LPs again."""
        import time
        t0 = time.perf_counter()
        dt = float(scenario.time.control_step)
        every = max(1, int(round(c.feasibility_every / dt)))
        Hf = max(1, int(round(min(c.feasibility_horizon, c.prediction_horizon) / dt)))
        n_steps = min(m.n_steps for m in models.values())
        dur = float(scenario.time.duration or (n_steps - 1) * dt)
        K = int(round(dur / dt))
        bmap = {b.node: b for b in scenario.boosters}
        path = key = None
        if cache_dir is not None:
            key = _cache_key(scenario, models, zones, starts, u_init, safety_zone,
                             (dt, every, Hf, K))
            path = Path(cache_dir) / key
            fs = _load(path, key, dt, every)
            if fs is not None:
                fs.wall_s = time.perf_counter() - t0
                return fs
        fs = FeasibilitySets(dt=dt, every_steps=every)
        for state, model in models.items():
            fs.boxes[state] = {}
            u_ref = np.zeros(model.n_inputs)
            for b, v in zip(scenario.booster_ids, u_init):
                if b in model.boosters:
                    u_ref[model.boosters.index(b)] = v
            for z in zones:
                if any(b not in model.boosters for b in z.boosters) or \
                        any(n not in model.nodes for n in z.nodes):
                    continue
                lo = np.array([scenario.band_of(n).low for n in z.nodes])
                hi = np.array([scenario.band_of(n).high for n in z.nodes])
                eps = np.array([safety_zone[n] for n in z.nodes])
                umin = np.array([bmap[b].u_min for b in z.boosters])
                umax = np.array([bmap[b].u_max for b in z.boosters])
                ks = np.arange(0, min(K, model.n_steps - 2) + 1, every)
                feas = np.full((ks.size, len(z.nodes), 2), np.nan)
                rob = np.full_like(feas, np.nan)
                yref = np.zeros((ks.size, len(z.nodes)))
                nz = [model.nodes.index(n) for n in z.nodes]
                tb_all = PredictionTerms.for_outputs(model.terms, model.n_outputs, model.n_inputs)
                tbc: dict = {}
                for t, k in enumerate(ks):
                    feas[t] = offset_boxes(model, z, int(k), Hf, starts[z.name], u_ref, umin, umax,
                                           lo, hi, _cache=tbc)
                    rob[t] = offset_boxes(model, z, int(k), Hf, starts[z.name], u_ref, umin, umax,
                                          lo + eps, hi - eps, _cache=tbc)
                    yref[t] = (model.free[k][nz]
                               + tb_all.one_step(int(k), np.tile(u_ref, (max(int(k), 1), 1)))[nz])
                fs.boxes[state][z.name] = {"k": ks, "times_s": ks * dt, "y_ref": yref,
                                           "feasible": feas, "robust": rob}
                fs.nodes[z.name] = list(z.nodes)
        fs.wall_s = time.perf_counter() - t0
        if path is not None:
            _save(path, key, fs)
        return fs

    def _at(self, state: str, agent: str, k0: int) -> int | None:
        b = self.boxes.get(state, {}).get(agent)
        if b is None or not len(b["k"]):
            return None
        i = int(np.searchsorted(b["k"], k0, side="right")) - 1
        return min(max(i, 0), len(b["k"]) - 1)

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
            # (NaN bounds compare False: outside, as before)
            res[name] = bool(((offset >= box[:, 0] - 1e-9) & (offset <= box[:, 1] + 1e-9)).all())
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


# --------------------------------------------------------------------------- disk cache

def _cache_key(scenario, models, zones, starts, u_init, safety_zone, grid) -> str:
    """The cache key (:func:`dwqc_cli.io.cache.make_key`) of everything the boxes depend on:
    models (by content), zones, bounds, bands, safety zone, blocking, grid, reference inputs."""
    bmap = {b.node: b for b in scenario.boosters}
    h = hashlib.sha256(b"feasibility-v3")
    for st_name, mdl in sorted(models.items()):
        h.update(st_name.encode() + mdl.content_sha256().encode())
    for z in zones:
        h.update(repr((z, [(bmap[b].u_min, bmap[b].u_max) for b in z.boosters],
                       [(scenario.band_of(n).low, scenario.band_of(n).high, safety_zone[n])
                        for n in z.nodes], np.asarray(starts[z.name]).tolist())).encode())
    h.update(repr((grid, np.round(np.asarray(u_init, float), 9).tolist())).encode())
    return make_key({"kind": "feasibility", "content_sha256": h.hexdigest()})


def _save(path: Path, key: str, fs: "FeasibilitySets") -> None:
    """The boxes as plain arrays (``boxes.npz``, no pickled objects) and their index
    (``boxes.json``) in a verified cache entry (:mod:`dwqc_cli.io.cache`); a failure to write
    only costs the next run the LPs."""
    arrays, index = {}, []
    for st, agents in fs.boxes.items():
        for ag, b in agents.items():
            i = len(index)
            index.append({"state": st, "agent": ag, "nodes": fs.nodes[ag]})
            for name in _ARRAYS:
                arrays[f"{i}_{name}"] = np.asarray(b[name])
    buf = io.BytesIO()
    np.savez(buf, **arrays)

    def write(staging: Path) -> None:
        (staging / "boxes.json").write_text(strict_json({"index": index}))
        (staging / "boxes.npz").write_bytes(buf.getvalue())
    put_entry(path, key, write)


_ARRAYS = ("k", "times_s", "y_ref", "feasible", "robust")


def _load(path: Path, key: str, dt: float, every: int) -> "FeasibilitySets | None":
    """The cached boxes when ``path`` is a verified entry for ``key`` (else None: a missing
    entry is computed, a corrupt or foreign one discarded with a notice and recomputed)."""
    if open_entry(path, key) is None:
        return None
    try:
        index = json.loads((path / "boxes.json").read_text())["index"]
        with np.load(path / "boxes.npz", allow_pickle=False) as z:
            arrays = {n: z[n] for n in z.files}
        fs = FeasibilitySets(dt=dt, every_steps=every)
        for i, ent in enumerate(index):
            fs.boxes.setdefault(ent["state"], {})[ent["agent"]] = {
                name: arrays[f"{i}_{name}"] for name in _ARRAYS}
            fs.nodes[ent["agent"]] = list(ent["nodes"])
        return fs
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        discard(path, f"cannot be read ({type(exc).__name__})")
        return None


# --------------------------------------------------------------------------- switching: auto

def sets_intersect(model_a, model_b, qp_a, qp_b, scenario, c, safety_zone: dict, k0: int,
                   u_ref: np.ndarray) -> bool:
    """Do the robustly feasible sets (offset boxes, thesis 4.2) of two controllers of one zone
    (zone QPs ``qp_a`` on ``model_a``, ``qp_b`` on ``model_b``) intersect at step k0, on the
    nodes of either? ``u_ref`` (B,): the inputs applied last, model booster order. The boxes
    block moves as the controllers do (``qp_a``'s block starts)."""
    nodes = tuple(dict.fromkeys(list(qp_a.zone.nodes) + list(qp_b.zone.nodes)))
    dt = float(scenario.time.control_step)
    Hf = max(1, int(round(min(c.feasibility_horizon, c.prediction_horizon) / dt)))
    bmap = {x.node: x for x in scenario.boosters}
    z = Zone(qp_a.zone.name, qp_a.zone.boosters, nodes)
    umin = np.array([bmap[x].u_min for x in z.boosters])
    umax = np.array([bmap[x].u_max for x in z.boosters])
    lo = np.array([scenario.band_of(n).low for n in nodes])
    hi = np.array([scenario.band_of(n).high for n in nodes])
    eps = np.array([safety_zone[n] for n in nodes])
    boxes = []
    for m in (model_a, model_b):
        try:
            box = offset_boxes(m, z, k0, Hf, qp_a.bstart, u_ref, umin, umax, lo + eps, hi - eps)
        except SolverError:      # a node this controller cannot influence: unbounded offset
            box = np.full((len(nodes), 2), np.nan)
        nz = [m.nodes.index(n) for n in nodes]
        tb = PredictionTerms.for_outputs(m.terms, m.n_outputs, m.n_inputs)
        yref = m.free[k0][nz] + tb.one_step(k0, np.tile(u_ref, (max(k0, 1), 1)))[nz]
        boxes.append((yref + box[:, 0], yref + box[:, 1]))
    (la, ha), (lb, hb) = boxes
    if np.any(np.isnan(la) | np.isnan(ha) | np.isnan(lb) | np.isnan(hb)):
        return False
    return bool(np.all(np.maximum(la, lb) <= np.minimum(ha, hb)))
