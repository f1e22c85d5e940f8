"""Plant faults switched on and off in an open EPANET project.

A fault is active for ``start <= t < end`` (``end`` = repair; none = to the end of the run).
Faults on one element compose: the element's original state is saved when its first fault
starts, every change of the set of active faults on it re-imposes their combined effect on that
original, and the original comes back when the last one ends. Combined effects:

- link status (pipe_break, pump_failure, valve_fault with ``status``): closed while any closing
  fault is active (a broken pipe carries no flow even through a valve stuck open), else open
  while a stuck-open valve fault is active; simple controls on the link are disabled meanwhile;
- valve setting / pipe minor loss (valve_fault with ``setting``): the latest-started one;
  ``check_scenario`` refuses overlapping valve faults on one link that disagree;
- node emitter (pipe_break outflow, pipe_leak): the original coefficient plus the sum of the
  active faults' coefficients (orifices at one node add up), in the network's flow units per
  pressure unit to the emitter exponent.

Pitfalls handled here: a pump with a speed pattern is reopened by its pattern, so a pump failure
clears the link pattern (and disables simple controls on the link) and restores both at repair;
forcing a valve's status makes EPANET forget its setting, so the saved setting is given back at
repair (that makes it active again); node ``LEAK_AREA`` set mid-run has no effect in EPANET
2.3.5, so breaks and leaks are emitters; and an emitter coefficient set back to 0 mid-run keeps
its last outflow, so a repaired node gets a negligible coefficient (1e-12) instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import epanet.toolkit as en

from dwqc_cli.config.models import PipeBreak, PipeLeak, PumpFailure, ValveFault
from dwqc_cli.config.units import active_between
from dwqc_cli.plant._toolkit import call
from dwqc_cli.plant.network import Network

PlantFault = PipeBreak | PipeLeak | ValveFault | PumpFailure
_EMITTER_OFF = 1e-12   # emitter coefficient that stands for "none" once one was set mid-run


def is_active(fault: Any, t: float) -> bool:
    """Whether ``fault`` acts at ``t`` (s): :func:`dwqc_cli.config.units.active_between`."""
    return active_between(fault.start, fault.end, t)


@dataclass
class _LinkOriginal:
    """A link's state before its first active fault, and what the faults changed."""

    status: float
    setting: float                 # valve SETTING, else pipe MINORLOSS
    pattern: float | None          # pumps only
    controls: list[int] = field(default_factory=list)
    forced_status: bool = False
    forced_setting: bool = False
    cleared_pattern: bool = False


class FaultSwitch:
    """Switches ``faults`` on/off in project ``ph`` as simulated time passes."""

    def __init__(self, ph: Any, network: Network, faults: list[PlantFault]):
        self.ph = ph
        self.net = network
        self.faults = list(faults)
        self.on: dict[str, bool] = {f.id: False for f in self.faults}
        self.events: list[tuple[float, str, str]] = []  # (t, fault id, 'on'|'off')
        self._links: dict[int, _LinkOriginal] = {}      # 1-based link index -> original
        self._emitters: dict[int, float] = {}           # 1-based node index -> original coeff

    # -- which elements a fault touches ------------------------------------------------------
    def _link_of(self, f: PlantFault) -> int | None:
        if isinstance(f, (PipeBreak, ValveFault, PumpFailure)):
            return self.net.link_index(f.link) + 1
        return None

    def _node_of(self, f: PlantFault) -> int | None:
        if isinstance(f, PipeBreak) and f.outflow is not None:
            return self.net.node_index(f.outflow.node or self.net.link_ends(f.link)[0]) + 1
        if isinstance(f, PipeLeak):
            return self.net.node_index(f.node or self.net.link_ends(f.link)[1]) + 1
        return None

    def _link_controls(self, j: int) -> list[int]:
        out = []
        for c in range(1, en.getcount(self.ph, en.CONTROLCOUNT) + 1):
            ctype, link, *_ = en.getcontrol(self.ph, c)
            if link == j and _control_enabled(self.ph, c):
                out.append(c)
        return out

    # -- switching ---------------------------------------------------------------------------
    def update(self, t: float) -> bool:
        """Apply every on/off transition due at time ``t`` (s). Returns True if any happened."""
        links: set[int] = set()
        nodes: set[int] = set()
        for f in self.faults:
            want = is_active(f, t)
            if want != self.on[f.id]:
                self.on[f.id] = want
                self.events.append((t, f.id, "on" if want else "off"))
                if (j := self._link_of(f)) is not None:
                    links.add(j)
                if (i := self._node_of(f)) is not None:
                    nodes.add(i)
        for j in sorted(links):
            self._apply_link(j, t)
        for i in sorted(nodes):
            self._apply_emitter(i, t)
        return bool(links or nodes)

    def _active(self, pred) -> list[PlantFault]:
        return [f for f in self.faults if self.on[f.id] and pred(f)]

    def _apply_link(self, j: int, t: float) -> None:
        active = self._active(lambda f: self._link_of(f) == j)
        ids = ", ".join(f"'{f.id}' ({f.type})" for f in active) or "none"
        what = f"setting link {self.net.link_ids[j - 1]} for faults {ids}"
        orig = self._links.get(j)
        if orig is not None:
            self._restore_link(j, orig, t, what)
        if not active:
            self._links.pop(j, None)
            return
        if orig is None:
            orig = self._capture_link(j)
            self._links[j] = orig
        self._impose_link(j, orig, active, t, what)

    def _capture_link(self, j: int) -> _LinkOriginal:
        kind = self.net.link_types[j - 1]
        prop = en.SETTING if kind == "valve" else en.MINORLOSS
        return _LinkOriginal(status=en.getlinkvalue(self.ph, j, en.STATUS),
                             setting=en.getlinkvalue(self.ph, j, prop),
                             pattern=en.getlinkvalue(self.ph, j, en.LINKPATTERN)
                             if kind == "pump" else None,
                             controls=self._link_controls(j))

    def _impose_link(self, j: int, orig: _LinkOriginal, active: list[PlantFault], t: float,
                     what: str) -> None:
        is_valve = self.net.link_types[j - 1] == "valve"
        closing = any(isinstance(f, (PipeBreak, PumpFailure))
                      or (isinstance(f, ValveFault) and f.status == "closed") for f in active)
        opening = any(isinstance(f, ValveFault) and f.status == "open" for f in active)
        settings = [f for f in active if isinstance(f, ValveFault) and f.status is None]
        if settings:
            latest = max(enumerate(settings), key=lambda kf: (kf[1].start, kf[0]))[1]
            call(en.setlinkvalue, self.ph, j, en.SETTING if is_valve else en.MINORLOSS,
                 float(latest.setting), what=what, at=t)
            orig.forced_setting = True
        if closing or opening:
            for c in orig.controls:
                en.setcontrolenabled(self.ph, c, 0)
            if any(isinstance(f, PumpFailure) for f in active) and orig.pattern is not None:
                call(en.setlinkvalue, self.ph, j, en.LINKPATTERN, 0, what=what, at=t)
                orig.cleared_pattern = True
            call(en.setlinkvalue, self.ph, j, en.STATUS, en.CLOSED if closing else en.OPEN,
                 what=what, at=t)
            orig.forced_status = True

    def _restore_link(self, j: int, orig: _LinkOriginal, t: float, what: str) -> None:
        """Give link ``j`` back its original state (what the active faults changed of it)."""
        is_valve = self.net.link_types[j - 1] == "valve"
        if is_valve and (orig.forced_status or orig.forced_setting):
            setting = orig.setting
            if not math.isfinite(setting) or abs(setting) >= 1e9:   # MISSING: use the .inp's
                setting = en.getlinkvalue(self.ph, j, en.INITSETTING)
            call(en.setlinkvalue, self.ph, j, en.SETTING, setting, what=what, at=t)
        elif orig.forced_setting:
            call(en.setlinkvalue, self.ph, j, en.MINORLOSS, orig.setting, what=what, at=t)
        if orig.forced_status and not is_valve:
            call(en.setlinkvalue, self.ph, j, en.STATUS,
                 en.OPEN if orig.status >= 1 else en.CLOSED, what=what, at=t)
        if orig.cleared_pattern:
            call(en.setlinkvalue, self.ph, j, en.LINKPATTERN, orig.pattern, what=what, at=t)
        if orig.forced_status:
            for c in orig.controls:
                en.setcontrolenabled(self.ph, c, 1)
        orig.forced_status = orig.forced_setting = orig.cleared_pattern = False

    def _apply_emitter(self, i: int, t: float) -> None:
        active = self._active(lambda f: self._node_of(f) == i)
        what = (f"setting the emitter of node {self.net.node_ids[i - 1]} for faults "
                + (", ".join(f"'{f.id}' ({f.type})" for f in active) or "none"))
        if i not in self._emitters:
            self._emitters[i] = en.getnodevalue(self.ph, i, en.EMITTER)
        base = self._emitters[i]
        total = base + sum(f.outflow.coefficient if isinstance(f, PipeBreak) else f.coefficient
                           for f in active)
        # EPANET 2.3.5 keeps the last emitter outflow of a node whose coefficient is set to 0
        # mid-run (the leak never ends); a negligible coefficient does end it
        call(en.setnodevalue, self.ph, i, en.EMITTER, total if total > 0 else _EMITTER_OFF,
             what=what, at=t)
        if not active:
            del self._emitters[i]


def _control_enabled(ph, index: int) -> bool:
    """Whether simple control ``index`` (1-based) is enabled. owa-epanet's binding takes the
    output as an ``int *`` (an ``intArray``), not as a return value."""
    out = en.intArray(1)
    en.getcontrolenabled(ph, index, out)
    return bool(out[0])
