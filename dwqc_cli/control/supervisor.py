"""Fault management unit and supervisory control unit (thesis 2.3.3, Figs 2.7-2.8, Alg. 5.1).

The fault management unit decides which plant faults are known at each control step:

* :class:`OracleDetector` learns of each scenario fault ``delay_steps`` control steps after it
  starts (and of its repair as long after it ends) — the thesis's assumption (fault 10:00,
  assessed 10:05).
* :class:`ResidualDetector` finds faults from measured link flows against EPANET's predicted
  hydraulics of each known operational state, and a pipe break from its own pipe: no flow
  while its ends' heads part (beyond the thesis).

The supervisory unit (:class:`Supervisor`) maps the known fault set to each zone's operational
state (normal / disturbed / emergency, from the partition stage) and runs, per zone, the
switching sequence of Algorithm 5.1: on a change assessed at step k_a the last agreed
trajectories are held (``hold_steps``), then the old and new controllers are blended with
omega = j / (Ts + 1), j = 1..Ts, and at k_a + hold + Ts + 1 the new controller is engaged alone
(omega = 1). Hard switching (omega = 1 at once) is used when asked for, or — in ``auto`` mode —
when the caller reports that the two controllers' robustly feasible sets intersect.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from dwqc_cli.config.models import PLANT_FAULTS
from dwqc_cli.config.units import active_between

STATES = ("normal", "disturbed", "emergency")


def plant_faults(faults: Iterable[Any]) -> list[Any]:
    """The faults that change the hydraulics (and so the operational state)."""
    return [f for f in faults if f.type in PLANT_FAULTS]


# --------------------------------------------------------------------------- detection

class OracleDetector:
    """Knows the scenario's plant faults, ``delay_steps`` control steps late."""

    mode = "oracle"

    def __init__(self, faults: Iterable[Any], control_step_s: float, delay_steps: int = 1):
        self.faults = plant_faults(faults)
        self.lag = delay_steps * control_step_s

    def update(self, time_s: float, measurements: Any = None) -> frozenset[str]:
        t = time_s - self.lag
        return frozenset(f.id for f in self.faults
                         if active_between(f.start, f.end, t))


H_TOL = 1e-6
"""Head difference (ft or m) beyond an open pipe's own headloss at which its two ends read
apart: EPANET's heads satisfy each open pipe's headloss equation far closer; a closed pipe
between two parts of a network differs by more (a closed 1 gpm loop pipe of a large network:
1e-4 ft)."""
MEET_STEPS = 2
"""Readings in a row for which an idle pipe's ends must meet while the break state has them
apart before that alone says the pipe is open again: a broken pipe whose two sides happen to
read within ``H_TOL`` at one step (both at one tank's level, say) then keeps its break."""
TANK_TOL = 1e-3
"""Head (ft or m) within which a tank reads empty or full (EPANET holds it at the level)."""
FLOW_FLOOR = 0.01
"""Floor of a link's residual scale, as a share of the network's median link flow (mean
absolute, normal state): a link that carries (almost) no water scores its solver noise against
this, not against its own near-zero mean."""


class ResidualDetector:
    """Finds the operational state whose predicted link flows explain the measured ones.

    ``predicted`` maps each candidate fault set (frozenset of fault ids; the empty set is the
    normal state) to a :class:`~dwqc_cli.plant.HydraulicRecord` of EPANET's hydraulics with
    those faults. A fault is declared when the normalised residual against the normal
    prediction exceeds ``threshold`` (relative to each link's mean absolute flow, floored at
    ``FLOW_FLOOR`` of the network's median one) and a fault state explains the measurement
    better than normal; a decision must repeat ``confirm_steps`` times before it is reported.
    Measurements with NaN flows are ignored.

    ``closed`` ({fault id: link index}, the faults that take a link out of service: a pipe
    break, a failed pump, a valve stuck closed) adds the fault's own signature, because the
    fault's predicted hydraulics hold it from t = 0, so after a break mid-run its tank levels
    and pump switching drift from the plant's. A closing fault whose link carries water is
    never chosen.

    ``ends`` ({fault id: (start node, end node) indices}, the closing faults on pipes)
    decides those from the pipe alone when the measurements carry node heads, whatever the
    other links read (pipes the normal state itself closes at times, check valves and
    controlled pipes, excepted). Carrying water (more than ``threshold`` of its mean flow,
    floored as the residual's scale): open. Else its ends are *apart* when their heads differ
    by more than twice what the open pipe shows at the flow read — its headloss there plus
    the scatter of EPANET's heads across it, both from the normal prediction — and
    ``H_TOL``: shut, the break is declared — so a break
    is seen when it happens even where the rest of the network hardly notices, and a pipe
    whose flow merely crosses zero is never taken for one. Else (the ends *meet*): open if
    the break state's prediction has them apart now: at once where they are apart even at the
    flow counted as none, else by the same test at the flow read for ``MEET_STEPS`` readings
    in a row (its repair is seen even if the pipe then carries nothing, its pump stopped, or a
    main is left idle by the repair: CHANGELOG.md 2026-12-24 11:05), else a closed and an
    idle pipe read alike and a declared break stays. A pipe fault is never chosen by the
    residual comparison.

    Without heads, and for pumps and valves: a closing fault is taken when the normal residual
    exceeds the threshold and its link reads (almost) no flow while the normal prediction has
    it flowing, and a declared one stays while its link reads no flow (the repair is its link
    flowing again). ``tanks`` ((N, 2) heads, ft or m: each tank's empty and full head, NaN
    elsewhere): a pipe at a tank that is empty or full reads no flow by itself (EPANET closes
    it), so no closing fault is taken on it then."""

    mode = "residual"

    def __init__(self, predicted: Mapping[frozenset[str], Any], threshold: float = 0.05,
                 confirm_steps: int = 1, links: np.ndarray | None = None,
                 closed: Mapping[str, int] | None = None,
                 ends: Mapping[str, tuple[int, int]] | None = None,
                 tanks: np.ndarray | None = None):
        if frozenset() not in predicted:
            raise ValueError("the normal state (empty fault set) must be among the candidates")
        self.predicted = dict(predicted)
        normal = self.predicted[frozenset()]
        mean = np.abs(normal.flow).mean(axis=0)
        floor = max(FLOW_FLOOR * float(np.median(mean)) if mean.size else 0.0, 1e-3)
        self.links = links if links is not None else np.arange(normal.flow.shape[1])
        self.scale = np.maximum(mean[self.links], floor)
        self.threshold = threshold
        self.confirm = max(1, confirm_steps)
        self.current: frozenset[str] = frozenset()
        self._candidate: frozenset[str] = frozenset()
        self._count = 0
        self._meets: dict[str, int] = {}       # fault id -> readings in a row its ends met
        self.residuals: list[tuple[float, float]] = []  # (t, residual against normal)
        self.closed = dict(closed or {})
        self._link_scale = np.maximum(mean, floor)      # all links (the closing faults)
        # pipes the normal state itself closes at times (check valves, controls): by flow
        self.ends = {f: e for f, e in (ends or {}).items()
                     if f in self.closed and normal.status[:, self.closed[f]].min() > 0}
        # {fault id: (headloss over flow, head scatter)} of its open pipe at no flow
        self.open_pipe = {f: self._open_pipe(normal, self.closed[f], e)
                          for f, e in self.ends.items()}
        # {fault id: (tank node, empty head, full head)} of the pipes at a tank
        self.tank_stops: dict[str, tuple[int, float, float]] = {}
        for f, e in (ends or {}).items() if tanks is not None else ():
            t = next((i for i in e if np.isfinite(tanks[i]).all()), None)
            if f in self.closed and t is not None:
                self.tank_stops[f] = (t, float(tanks[t, 0]), float(tanks[t, 1]))

    def _open_pipe(self, normal: Any, j: int, ends: tuple[int, int]) -> tuple[float, float]:
        """(ratio, scatter) of open pipe ``j`` at the flows read as none (at most ``q_eps``):
        the largest headloss over flow there, and how far EPANET's heads across it stray
        beyond that headloss, both from the normal prediction. The ratio grows with the flow
        (EPANET's headloss is linear at low flow, then a power of it), so its value at the
        lowest flows above ``q_eps`` bounds it (the median of the ten lowest; a pipe that
        never carries more: its largest open head difference over ``q_eps``); the scatter
        is the largest excess of the head difference over ratio x flow at flows below."""
        q_eps = self._link_scale[j] * self.threshold
        q = np.abs(normal.flow[:, j])
        dh = np.abs(normal.head[:, ends[0]] - normal.head[:, ends[1]])
        big = q >= q_eps
        if big.any():
            low = np.argsort(q[big])[:10]
            ratio = float(np.median(dh[big][low] / q[big][low]))
        else:
            ratio = float(dh.max()) / q_eps if dh.size else 0.0
        small = ~big
        scatter = float(np.max(dh[small] - ratio * q[small], initial=0.0))
        return ratio, max(scatter, 0.0)

    def _residual(self, state: frozenset[str], t: float, q: np.ndarray) -> float:
        rec = self.predicted[state]
        pred = rec.flow[rec.at(t), self.links]
        ok = ~np.isnan(q)
        return float(np.max(np.abs(q[ok] - pred[ok]) / self.scale[ok])) if ok.any() else 0.0

    def _apart(self, fid: str, q: float, dh: float) -> bool:
        """Whether head difference ``dh`` across pipe fault ``fid``'s pipe is more than the
        open pipe shows at flow ``q``: twice its headloss and scatter, ``H_TOL`` more."""
        ratio, scatter = self.open_pipe[fid]
        return abs(dh) > 2.0 * (ratio * abs(q) + scatter) + H_TOL

    def _pipe_shut(self, fid: str, k: int, flow: np.ndarray, head: np.ndarray) -> bool | None:
        """Whether pipe fault ``fid`` holds at normal-state step ``k`` by its pipe's reading
        (class docstring): True shut, False open, None (ends meet, both states alike) keep."""
        j, (a, b) = self.closed[fid], self.ends[fid]
        s = self._link_scale[j] * self.threshold
        met = self._meets.pop(fid, 0)
        if abs(flow[j]) > s:
            return False
        if self._apart(fid, flow[j], head[a] - head[b]):
            return True
        fault = self.predicted.get(frozenset({fid}))
        if fault is not None:
            i = fault.at(self.predicted[frozenset()].times[k])
            dh_shut = fault.head[i, a] - fault.head[i, b]
            if self._apart(fid, s, dh_shut):    # apart even at the flow counted as none
                return False
            if self._apart(fid, flow[j], dh_shut):
                self._meets[fid] = met + 1      # open once it held MEET_STEPS readings
                return False if met + 1 >= MEET_STEPS else None
        return None

    def _links_state(self, time_s: float, flow: np.ndarray, head: np.ndarray | None
                     ) -> tuple[set, set, set]:
        """(shut, flowing, seen) closing faults. With heads, a pipe fault is decided by its
        pipe (:meth:`_pipe_shut`): shut and seen, open (counted as flowing), or kept as
        declared (shut while it is the one declared). A pipe at an empty or full tank reading no
        flow is kept as declared, else counted as flowing. Otherwise shut: its link reads (almost)
        no flow while the normal prediction has it flowing, or while the fault is the one
        declared; flowing: its link carries water."""
        normal = self.predicted[frozenset()]
        k = normal.at(time_s)
        pred = normal.flow[k]
        shut, flowing, seen = set(), set(), set()
        for fid, j in self.closed.items():
            q, s = flow[j], self._link_scale[j] * self.threshold
            if not np.isfinite(q):
                continue
            ends = self.ends.get(fid) if head is not None else None
            if abs(q) <= s and self._tank_stopped(fid, head):
                # its tank is empty or full: EPANET closes the pipe itself; kept if declared
                (shut if fid in self.current else flowing).add(fid)
                continue
            if ends is not None and np.isfinite(head[list(ends)]).all():
                got = self._pipe_shut(fid, k, flow, head)
                if got is None:
                    got = True if fid in self.current else None
                if got:
                    shut.add(fid)
                    seen.add(fid)
                elif got is False:
                    flowing.add(fid)
            elif abs(q) > s:
                flowing.add(fid)
            elif abs(pred[j]) > s or fid in self.current:
                shut.add(fid)
        return shut, flowing, seen

    def _tank_stopped(self, fid: str, head: np.ndarray | None) -> bool:
        """Whether pipe fault ``fid``'s pipe is at a tank that is now empty or full (its
        head at its lowest or highest level), when EPANET closes the pipe by itself."""
        got = self.tank_stops.get(fid)
        if got is None or head is None or not np.isfinite(head[got[0]]):
            return False
        i, empty, full = got
        return bool(head[i] <= empty + TANK_TOL or head[i] >= full - TANK_TOL)

    def _closed_state(self, shut: set) -> frozenset[str] | None:
        """The largest candidate state made only of the ``shut`` closing faults."""
        cands = [s for s in self.predicted if s and s <= shut]
        return max(cands, key=len) if cands else None

    def update(self, time_s: float, measurements: Any) -> frozenset[str]:
        """The fault set known after reading ``measurements`` (``flow`` per link, optional
        ``head`` per node) at ``time_s`` (s)."""
        flow = np.asarray(measurements.flow, dtype=float)
        head = getattr(measurements, "head", None)
        head = None if head is None else np.asarray(head, dtype=float)
        q = flow[self.links]
        r_normal = self._residual(frozenset(), time_s, q)
        self.residuals.append((time_s, r_normal))
        shut, flowing, seen = (self._links_state(time_s, flow, head) if self.closed
                               else (set(), set(), set()))
        closed = self._closed_state(shut) if shut else None
        decided = set(self.ends) if head is not None else set()   # by their pipe alone
        sticky = closed is not None and closed <= self.current
        if closed is not None and (r_normal > self.threshold or sticky or closed & seen):
            decision = closed
        elif r_normal <= self.threshold:
            decision = frozenset()
        else:
            # a state with a closing fault whose link carries water is not the plant's
            scores = {s: self._residual(s, time_s, q) for s in self.predicted
                      if s and not (s & flowing) and not (s & (decided - shut))}
            best = min(scores, key=scores.get) if scores else frozenset()
            decision = best if best and scores[best] < r_normal else frozenset()
        if decision == self._candidate:
            self._count += 1
        else:
            self._candidate, self._count = decision, 1
        if self._count >= self.confirm:
            self.current = decision
        return self.current


def closing_faults(faults: Iterable[Any], network: Any) -> tuple[dict, dict]:
    """The faults that take a link out of service, as the residual detector reads them.

    Parameters
    ----------
    faults : iterable of Fault
        The scenario's faults (the candidate states' faults).
    network : Network or None

    Returns
    -------
    closed : dict
        {fault id: link index} of pipe breaks, pump failures and valves stuck closed.
    ends : dict
        {fault id: (start node index, end node index)} of those on pipes (the head test).
    """
    closed, ends = {}, {}
    if network is None:
        return closed, ends
    for f in faults:
        shut = f.type in ("pipe_break", "pump_failure") or (
            f.type == "valve_fault" and getattr(f, "status", None) == "closed")
        if shut and network.has_link(f.link):
            j = network.link_index(f.link)
            closed[f.id] = j
            if network.link_types[j] == "pipe":
                ends[f.id] = tuple(int(i) for i in network.link_nodes[j])
    return closed, ends


def tank_heads(network: Any) -> np.ndarray:
    """(N, 2) each tank's empty and full head (elevation + min / max level, ft or m), NaN at
    the other nodes."""
    out = np.full((len(network.node_ids), 2), np.nan)
    for tid, (lo, hi) in getattr(network, "tank_levels", {}).items():
        i = network.node_index(tid)
        out[i] = network.elevation[i] + lo, network.elevation[i] + hi
    return out


def residual_detector(scenario: Any, network: Any, predicted: Mapping[frozenset[str], Any]
                      ) -> ResidualDetector:
    """The residual detector of ``scenario``'s controller settings (``fault_detection``).

    Parameters
    ----------
    scenario : Scenario
        Its faults name the closing links; ``controller.fault_detection.threshold`` is used.
    network : Network or None
    predicted : dict
        {fault set: HydraulicRecord} of every candidate operational state, normal included.

    Returns
    -------
    ResidualDetector
    """
    closed, ends = closing_faults(scenario.faults, network)
    tanks = None if network is None else tank_heads(network)
    return ResidualDetector(predicted, threshold=scenario.controller.fault_detection.threshold,
                            closed=closed, ends=ends, tanks=tanks)


# --------------------------------------------------------------------------- supervision

@dataclass(frozen=True)
class SwitchStatus:
    """One zone at one control step.

    ``state``: the operational state now in force for the zone; ``previous``: the one being
    left while switching; ``phase``: 'steady', 'hold' (last agreed trajectories applied) or
    'blend'; ``omega``: weight of the new controller (1 = new alone)."""

    zone: str
    state: str
    previous: str
    phase: str
    omega: float
    faults: frozenset[str]
    previous_faults: frozenset[str] = frozenset()

    @property
    def switching(self) -> bool:
        return self.phase != "steady"


@dataclass
class _ZoneTrack:
    state: str = "normal"
    previous: str = "normal"
    faults: frozenset[str] = frozenset()
    previous_faults: frozenset[str] = frozenset()
    step: int = -1          # steps since the change was assessed (-1: steady)
    hard: bool = False


@dataclass
class Supervisor:
    """Per-zone operational state machine with soft/hard switching (Algorithm 5.1).

    ``zone_states(faults) -> {zone: state}`` comes from the partition stage; ``detector`` is an
    Oracle- or ResidualDetector. ``mode``: 'soft', 'hard' or 'auto' (hard when
    ``sets_intersect(zone, old_faults, new_faults)`` says the robustly feasible sets of the two
    controllers intersect at the current state)."""

    zones: list[str]
    zone_states: Callable[[frozenset[str]], Mapping[str, str]]
    detector: Any
    steps: int = 2
    hold_steps: int = 1
    mode: str = "auto"
    sets_intersect: Callable[[str, frozenset[str], frozenset[str]], bool] | None = None
    tracks: dict[str, _ZoneTrack] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    known: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        states = self.zone_states(frozenset())
        self.tracks = {z: _ZoneTrack(state=states.get(z, "normal"),
                                     previous=states.get(z, "normal")) for z in self.zones}

    def _omega(self, tr: _ZoneTrack) -> tuple[str, float]:
        if tr.step < 0:
            return "steady", 1.0
        if tr.hard:
            return ("hold", 0.0) if tr.step < self.hold_steps else ("steady", 1.0)
        if tr.step < self.hold_steps:
            return "hold", 0.0
        j = tr.step - self.hold_steps + 1  # 1..Ts while blending
        if j <= self.steps:
            return "blend", j / (self.steps + 1)
        return "steady", 1.0

    def update(self, k: int, time_s: float, measurements: Any) -> dict[str, SwitchStatus]:
        """Assess the plant at step ``k`` (time ``time_s``) and return each zone's status."""
        known = self.detector.update(time_s, measurements)
        if known != self.known:
            self.events.append({"time_s": float(time_s), "time_h": time_s / 3600.0,
                                "event": "assessed", "faults": sorted(known),
                                "previous_faults": sorted(self.known)})
        self.known = known
        states = self.zone_states(known)
        out: dict[str, SwitchStatus] = {}
        for z in self.zones:
            tr = self.tracks[z]
            new_state = states.get(z, "normal")
            if known != tr.faults:
                # a change of operational state (the zone's state, or its model, changes)
                hard = self.mode == "hard" or (
                    self.mode == "auto" and self.sets_intersect is not None
                    and self.sets_intersect(z, tr.faults, known))
                tr.previous, tr.previous_faults = tr.state, tr.faults
                tr.state, tr.faults = new_state, known
                tr.step, tr.hard = 0, hard
                if tr.previous != tr.state or tr.previous_faults != tr.faults:
                    self.events.append({"time_s": float(time_s), "time_h": time_s / 3600.0,
                                        "zone": z, "event": "switch", "from": tr.previous,
                                        "to": tr.state, "switching": "hard" if hard else "soft",
                                        "faults": sorted(known)})
            phase, omega = self._omega(tr)
            if phase == "steady" and tr.step >= 0:
                if tr.step > 0:
                    self.events.append({"time_s": float(time_s), "time_h": time_s / 3600.0,
                                        "zone": z, "event": "engaged", "state": tr.state})
                tr.step = -1
                tr.previous, tr.previous_faults = tr.state, tr.faults
            elif tr.step >= 0:
                tr.step += 1
            out[z] = SwitchStatus(zone=z, state=tr.state, previous=tr.previous, phase=phase,
                                  omega=omega, faults=tr.faults,
                                  previous_faults=tr.previous_faults)
            self.rows.append({"time_s": float(time_s), "zone": z, "state": tr.state,
                              "previous": tr.previous, "phase": phase, "omega": omega,
                              "faults": ",".join(sorted(tr.faults))})
        return out
