"""Fault management unit and supervisory control unit (thesis 2.3.3, Figs 2.7-2.8, Alg. 5.1).

The fault management unit decides which plant faults are known at each control step:

* :class:`OracleDetector` learns of each scenario fault ``delay_steps`` control steps after it
  starts (and of its repair as long after it ends) — the thesis's assumption (fault 10:00,
  assessed 10:05).
* :class:`ResidualDetector` finds faults from measured link flows against EPANET's predicted
  hydraulics of each known operational state (beyond the thesis).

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


class ResidualDetector:
    """Finds the operational state whose predicted link flows explain the measured ones.

    ``predicted`` maps each candidate fault set (frozenset of fault ids; the empty set is the
    normal state) to a :class:`~dwqc_cli.plant.HydraulicRecord` of EPANET's hydraulics with
    those faults. A fault is declared when the normalised residual against the normal
    prediction exceeds ``threshold`` (relative to each link's mean absolute flow) and a fault
    state explains the measurement better than normal; a decision must repeat
    ``confirm_steps`` times before it is reported. Measurements with NaN flows are ignored.

    ``closed`` ({fault id: link index}, the faults that take a link out of service: a pipe
    break, a failed pump, a valve stuck closed) adds the fault's own signature: the fault's
    predicted hydraulics hold it from t = 0, so after a break mid-run its tank levels and pump
    switching drift from the plant's and its residual can stay above the normal one (Net3,
    pipe 60: 13-17 against 8-9) although the plant is in that state. So when the normal
    residual exceeds the threshold, the largest candidate state whose closed links all carry
    (almost) no flow while the normal prediction has them flowing is taken; a declared one
    stays while its link reads no flow (the repair is its pipe flowing again), and a state with
    a closing fault whose link carries water is never chosen; otherwise the residual comparison
    decides as above (leaks, partial valve faults)."""

    mode = "residual"

    def __init__(self, predicted: Mapping[frozenset[str], Any], threshold: float = 0.05,
                 confirm_steps: int = 1, links: np.ndarray | None = None,
                 closed: Mapping[str, int] | None = None):
        if frozenset() not in predicted:
            raise ValueError("the normal state (empty fault set) must be among the candidates")
        self.predicted = dict(predicted)
        normal = self.predicted[frozenset()]
        self.links = links if links is not None else np.arange(normal.flow.shape[1])
        self.scale = np.abs(normal.flow[:, self.links]).mean(axis=0) + 1e-3
        self.threshold = threshold
        self.confirm = max(1, confirm_steps)
        self.current: frozenset[str] = frozenset()
        self._candidate: frozenset[str] = frozenset()
        self._count = 0
        self.residuals: list[tuple[float, float]] = []  # (t, residual against normal)
        self.closed = dict(closed or {})
        self._link_scale = np.abs(normal.flow).mean(axis=0) + 1e-3

    def _residual(self, state: frozenset[str], t: float, q: np.ndarray) -> float:
        rec = self.predicted[state]
        pred = rec.flow[rec.at(t), self.links]
        ok = ~np.isnan(q)
        return float(np.max(np.abs(q[ok] - pred[ok]) / self.scale[ok])) if ok.any() else 0.0

    def _links_state(self, time_s: float, flow: np.ndarray) -> tuple[set, set]:
        """(shut, flowing) closing faults: shut — its link reads (almost) no flow while the
        normal prediction has it flowing, or while the fault is the one declared (a declared
        break stays until its pipe flows again); flowing — its link carries water, so the plant
        is not in a state with that fault."""
        normal = self.predicted[frozenset()]
        pred = normal.flow[normal.at(time_s)]
        shut, flowing = set(), set()
        for fid, j in self.closed.items():
            q, s = flow[j], self._link_scale[j] * self.threshold
            if not np.isfinite(q):
                continue
            if abs(q) > s:
                flowing.add(fid)
            elif abs(pred[j]) > s or fid in self.current:
                shut.add(fid)
        return shut, flowing

    def _closed_state(self, shut: set) -> frozenset[str] | None:
        """The largest candidate state made only of the ``shut`` closing faults."""
        cands = [s for s in self.predicted if s and s <= shut]
        return max(cands, key=len) if cands else None

    def update(self, time_s: float, measurements: Any) -> frozenset[str]:
        flow = np.asarray(measurements.flow, dtype=float)
        q = flow[self.links]
        r_normal = self._residual(frozenset(), time_s, q)
        self.residuals.append((time_s, r_normal))
        shut, flowing = self._links_state(time_s, flow) if self.closed else (set(), set())
        closed = self._closed_state(shut) if shut else None
        sticky = closed is not None and closed <= self.current
        if r_normal <= self.threshold and not sticky:
            decision = frozenset()
        elif closed is not None:
            decision = closed
        else:
            # a state with a closing fault whose link carries water is not the plant's
            scores = {s: self._residual(s, time_s, q) for s in self.predicted
                      if s and not (s & flowing)}
            best = min(scores, key=scores.get) if scores else frozenset()
            decision = best if best and scores[best] < r_normal else frozenset()
        if decision == self._candidate:
            self._count += 1
        else:
            self._candidate, self._count = decision, 1
        if self._count >= self.confirm:
            self.current = decision
        return self.current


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
