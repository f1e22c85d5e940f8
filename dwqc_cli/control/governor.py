"""No harm against constant dosing: a governor that hands a booster back to its constant dose
when the run's own record says the MPC is doing harm there.

Each control step, per booster ``b`` with constant dose ``c_b`` (its ``initial``: the best
constant ``dwqc scenario new`` found, the constant-dosing yardstick's value) and the monitored
nodes it controls (the partition's normal state), the evidence is the nominal plant's run of
every booster at its initial value (the planning layer's, known before the run:
:class:`dwqc_cli.control.inputs.Plan` ``y_constant``). Of the booster's nodes, those that run
holds in band less than half of the evaluation window (``UNHELD_SHARE``: the generator's "not
held" test) are nodes the constant cannot hold; the others it holds. Where it holds them all,
the step counts against the MPC when one of them reads out of band on the side the MPC pushed it
(above the band while the MPC asks for more than ``c_b``, or below it while it asks for less),
the constant held all of them in band at that time, and none reads out on the other side (then
the MPC is trading one node against another, which a constant cannot do better). Where the
booster also controls nodes the constant cannot hold, the MPC may trade for those, but node for
node: the step counts when more of the nodes the constant holds, and held then, read out on the
MPC's side than nodes it cannot hold read in band, none of the nodes it holds reading out on the
other side (an MPC that doses less to pull down a node the constant leaves above the band, and
loses three nodes the constant held, is doing harm; one that pushes a held node over the band
while others the constant holds read below it is not judged: the plant is not where the nominal
run is). While the controller's fault management knows of a fault, nothing counts: the nominal
plant's run says nothing about the faulted one. After a known fault (from the first step the
fault management knows none again to the run's end) the nominal run says nothing about the
repaired plant either (its tanks and pipes hold the fault's water for hours): the evidence is
then the MPC's own model against the plant — the measured chlorine plus the model's change of it
had the booster been held at ``c_b`` since the start (the inner controller's ``held_response``;
without it, nothing counts) — and a step counts against the MPC when that estimate puts more of
the booster's nodes in band than the measurements do (a trade-off between its nodes included:
the estimate weighs it), judged over ``window_after_fault`` (30 min: the repair's transient
lasts about the model's memory, a few hours, which a 2 h record sees only when it is mostly
over; each step's estimate is direct evidence, not a run of another plant, so a short record
suffices). When such steps fill at least ``share`` of the last ``window``, the booster is set to
``c_b`` for ``hold`` (each further fallback of that booster doubles it, up to ``max_hold``);
then the MPC has it again. The MPC keeps running throughout and sees what was applied
(``measurements.injection``), so it resumes from the plant's real state.

Only measurements and what was known before the run are read (the sensors, as the controller
sees them, and the nominal plant's constant run), never the plant's truth or a run of the
future. Without the nominal constant run (no feedforward plan) the governor only watches:
nothing says the constant would do better. Every fallback is recorded (kpis.json
``governor``).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from dwqc_cli.config.bands import IN_BAND_TOL, band_arrays, in_band, window_steps
from dwqc_cli.control.base import ControllerOutputs
from dwqc_cli.planning.values import initial_values

U_TOL = 1e-6        # mg/L: the MPC's value this close to the constant is "the constant"
# a node the constant dose holds in band less than this share of the evaluation window on the
# nominal plant is one it cannot hold (the generator's "not held" test, the same share)
UNHELD_SHARE = 0.5


class Governed:
    """``inner`` (an MPC controller) under the governor of the module docstring.

    Parameters
    ----------
    inner
        The controller (``make_step``, ``outputs``, ``stats``); other attributes are its own.
    constant
        (B,) each booster's constant dose, scenario order (mg/L; MASS boosters mg/min).
    nodes_of
        (B,) lists of monitored-node indices (measurement order) each booster controls.
    low, high
        (M,) each monitored node's band, mg/L.
    settings
        :class:`dwqc_cli.config.models.Governor`.
    dt
        Control step, s.
    boosters
        Booster ids, scenario order (for the records).
    const_held
        (K+1, M) bool: the constant dose held the node in band at step k on the nominal plant;
        None: no evidence, no fallback.
    unheld
        (M,) bool: the nodes the constant dose cannot hold (in band less than ``UNHELD_SHARE``
        of the evaluation window on the nominal plant); None: from all of ``const_held``'s
        steps.
    """

    def __init__(self, inner: Any, constant: np.ndarray, nodes_of: list[list[int]],
                 low: np.ndarray, high: np.ndarray, settings, dt: float,
                 boosters: list[str], const_held: np.ndarray | None = None,
                 unheld: np.ndarray | None = None):
        self.inner = inner
        self.constant = np.asarray(constant, dtype=float)
        self.nodes_of = [np.asarray(n, dtype=np.int64) for n in nodes_of]
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.window = max(1, int(round(settings.window / dt)))
        self.window_after_fault = max(1, int(round(settings.window_after_fault / dt)))
        self.share = float(settings.share)
        self.hold0 = max(1, int(round(settings.hold / dt)))
        self.max_hold = max(self.hold0, int(round(settings.max_hold / dt)))
        self.boosters = list(boosters)
        self.const_held = None if const_held is None else np.asarray(const_held, dtype=bool)
        B = len(self.boosters)
        self.dt = float(dt)
        self.record = [deque(maxlen=self.window) for _ in range(B)]
        if unheld is None and self.const_held is not None:
            unheld = self.const_held.mean(axis=0) < UNHELD_SHARE
        self.unheld = (np.zeros(self.low.size, bool) if unheld is None
                       else np.asarray(unheld, dtype=bool))
        self.until = np.full(B, -1, dtype=np.int64)      # fallback until this step (exclusive)
        self.next_hold = np.full(B, self.hold0, dtype=np.int64)
        self.fallbacks: list[dict] = []
        self.monitored: list[str] | None = None
        self.steps_on_constant = np.zeros(B, dtype=np.int64)
        self.after_fault = False       # a fault was known and is no longer (module docstring)
        self.model_nodes_of = self.nodes_of   # the nodes judged on the model's evidence
        self.end_s = float("inf")     # the run's end (s): a fallback's recorded end stops there

    @classmethod
    def of(cls, inner: Any, scenario, network, controls: dict[str, list[str]],
           y_constant: np.ndarray | None = None) -> "Governed":
        """``inner`` governed per the scenario's ``controller.governor`` with the partition's
        normal-state ``controls`` (booster id -> monitored node ids) and the nominal plant's
        constant-dosing chlorine ``y_constant`` ((K+1, M) mg/L, or None)."""
        mon = scenario.monitored_ids
        low, high = band_arrays(scenario)
        dt = float(scenario.time.control_step)
        held = unheld = None
        if y_constant is not None:
            held = in_band(np.asarray(y_constant, float), low, high)
            w = window_steps(scenario, dt, len(held))
            unheld = held[w if w.size else slice(None)].mean(axis=0) < UNHELD_SHARE
        nodes_of = [[mon.index(n) for n in controls.get(b, []) if n in mon]
                    for b in scenario.booster_ids]
        gov = cls(inner, initial_values(scenario, network), nodes_of, low, high,
                  scenario.controller.governor, dt, scenario.booster_ids, held, unheld)
        gov.monitored = list(mon)
        if scenario.time.duration is not None:
            gov.end_s = float(scenario.time.duration)
        model = _normal_model(inner)
        if model is not None:         # after a fault: every node the booster's model reaches,
            from dwqc_cli.control.cooperation import inflow_reach, reach_of   # itself or through
            #                               the SETPOINT boosters whose inflow it feeds
            reached = [reach_of(model, (b, *inflow_reach(model, (b,)))) if b in model.boosters
                       else set() for b in scenario.booster_ids]
            gov.model_nodes_of = [np.union1d(nodes_of[i], [mon.index(n) for n in r if n in mon]
                                             ).astype(np.int64) for i, r in enumerate(reached)]
        return gov

    def __getattr__(self, name: str) -> Any:       # the inner controller's own attributes
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray | None:
        """The MPC's values, with each booster in fallback at its constant dose (mg/L)."""
        u = self.inner.make_step(time_s, measurements)
        if u is None:
            return None
        u = np.asarray(u, dtype=float).copy()
        k = int(round(time_s / self.dt))
        y = np.asarray(getattr(measurements, "chlorine", ()), dtype=float)
        above = y > self.high + IN_BAND_TOL          # NaN (a dropout) is neither
        below = y < self.low - IN_BAND_TOL
        sup = getattr(self.inner, "supervisor", None)
        known = bool(sup is not None and getattr(sup, "known", None))
        if known and not self.after_fault:      # from now on the record of the model's evidence
            self.after_fault = True
            self.window = self.window_after_fault
            self.record = [deque(rec, maxlen=self.window) for rec in self.record]
        for b, nodes in enumerate(self.nodes_of):
            if k < self.until[b]:
                u[b] = self.constant[b]
                self.steps_on_constant[b] += 1
                continue
            more, less = u[b] > self.constant[b] + U_TOL, u[b] < self.constant[b] - U_TOL
            if known:                 # the nominal plant's run is no evidence on a faulted one
                harm = False
            elif self.after_fault:
                harm = self._harm_on_model(k, b, self.model_nodes_of[b], y, more or less)
            else:
                harm = self._harm(k, nodes, y, above, below, more, less)
            rec = self.record[b]
            rec.append(harm)
            if len(rec) == self.window and sum(rec) >= self.share * self.window:
                judged = self.model_nodes_of[b] if self.after_fault else nodes
                self._fall_back(b, k, time_s, "above" if more else "below", judged,
                                "model" if self.after_fault else "nominal")
                u[b] = self.constant[b]
                self.steps_on_constant[b] += 1
        return u

    def _harm(self, k: int, nodes: np.ndarray, y: np.ndarray, above: np.ndarray,
              below: np.ndarray, more: bool, less: bool) -> bool:
        """Step k counts against the MPC for a booster with ``nodes`` (measurement order;
        module docstring), from the measurements ``y`` (mg/L; ``above`` / ``below``: out of
        band on that side) and the side the MPC pushed (``more`` / ``less`` than the
        constant)."""
        if not nodes.size or not above.size or self.const_held is None or not (more or less):
            return False
        un = self.unheld[nodes]
        ok = self.const_held[min(k, len(self.const_held) - 1), nodes]
        hi, lo = above[nodes], below[nodes]
        side, other = (hi, lo) if more else (lo, hi)
        if not un.any():              # the constant holds every node of the booster
            return bool(side.any() and ok.all() and not other.any())
        if (other & ~un).any():
            return False              # a node the constant holds is pushed the other way
        lost = int((side & ok & ~un).sum())
        gained = int((un & ~hi & ~lo & np.isfinite(y[nodes])).sum())   # NaN: a dropout
        return lost > gained

    def _harm_on_model(self, k: int, b: int, nodes: np.ndarray, y: np.ndarray,
                       moved: bool) -> bool:
        """After a known fault: step k counts against the MPC for booster ``b`` when the
        measurements ``y`` (mg/L, measurement order) plus the model's change of them had ``b``
        been held at its constant put more of its ``nodes`` in band (module docstring)."""
        held = getattr(self.inner, "held_response", None)
        if not nodes.size or not y.size or not moved or held is None:
            return False
        dy = held(k, b, float(self.constant[b]))
        if dy is None:
            return False
        lo, hi = self.low[nodes], self.high[nodes]
        now = int(in_band(y[nodes], lo, hi).sum())          # NaN (a dropout): in neither
        alt = int(in_band(y[nodes] + np.asarray(dy, float)[nodes], lo, hi).sum())
        return alt > now

    def _fall_back(self, b: int, k: int, time_s: float, side: str, nodes: np.ndarray,
                   evidence: str = "nominal") -> None:
        hold = int(self.next_hold[b])
        self.until[b] = k + hold
        self.next_hold[b] = min(2 * hold, self.max_hold)
        self.record[b].clear()
        self.fallbacks.append({"booster": self.boosters[b], "start_s": float(time_s),
                               "end_s": float(min(time_s + hold * self.dt, self.end_s)),
                               "side": side,
                               "nodes": [int(n) for n in nodes],
                               "constant": float(self.constant[b]), "evidence": evidence})

    def summary(self, monitored: list[str] | None = None) -> dict:
        """kpis.json ``governor``: the fallbacks (booster, start/end s, the side the MPC pushed,
        the nodes judged, the constant dose, the evidence: ``nominal`` the nominal plant's
        constant run, ``model`` after a fault the model's estimate against the measurements)
        and each booster's steps on its constant."""
        falls = [dict(f, nodes=[monitored[n] for n in f["nodes"]] if monitored else f["nodes"])
                 for f in self.fallbacks]
        return {"enabled": True, "evidence": self.const_held is not None, "fallbacks": falls,
                "steps_on_constant": {b: int(n) for b, n in
                                      zip(self.boosters, self.steps_on_constant)},
                "units": {"start_s": "s", "end_s": "s", "constant": "mg/L (MASS: mg/min)"}}

    def outputs(self) -> ControllerOutputs:
        """The inner controller's outputs, with kpis ``governor``."""
        inner = getattr(self.inner, "outputs", None)
        out = inner() if callable(inner) else ControllerOutputs()
        out.kpis["governor"] = self.summary(self.monitored)
        return out


def _normal_model(inner: Any):
    """The normal state's identified model of an MPC controller (RFMPC, its fault-switched
    form, DSSRFMPC), or None."""
    for c in (inner, getattr(inner, "normal", None)):
        m = getattr(c, "model", None) if c is not None else None
        if m is not None and hasattr(m, "terms"):
            return m
    sets = getattr(inner, "sets", None)
    st = sets.get(frozenset()) if isinstance(sets, dict) else None
    return getattr(st, "model", None)
