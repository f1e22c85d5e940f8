"""Plant faults switched on and off in an open EPANET project.

A fault is active for ``start <= t < end`` (``end`` = repair; none = to the end of the run).
Pitfalls handled here: a pump with a speed pattern is reopened by its pattern, so a pump failure
clears the link pattern (and disables simple controls on the link) and restores both at repair;
node ``LEAK_AREA`` set mid-run has no effect in EPANET 2.3.5, so breaks and leaks are emitters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import epanet.toolkit as en

from dwqc_cli.config.models import PipeBreak, PipeLeak, PumpFailure, ValveFault
from dwqc_cli.plant._toolkit import call
from dwqc_cli.plant.network import Network

PlantFault = PipeBreak | PipeLeak | ValveFault | PumpFailure


def is_active(fault: Any, t: float) -> bool:
    return fault.start <= t and (fault.end is None or t < fault.end)


@dataclass
class _Saved:
    values: list[tuple[str, int, int, float]] = field(default_factory=list)  # (kind, idx, prop, v)
    controls: list[int] = field(default_factory=list)


class FaultSwitch:
    """Switches ``faults`` on/off in project ``ph`` as simulated time passes."""

    def __init__(self, ph: Any, network: Network, faults: list[PlantFault]):
        self.ph = ph
        self.net = network
        self.faults = list(faults)
        self.on: dict[str, bool] = {f.id: False for f in self.faults}
        self._saved: dict[str, _Saved] = {}
        self.events: list[tuple[float, str, str]] = []  # (t, fault id, 'on'|'off')

    # -- helpers -----------------------------------------------------------------------------
    def _set_link(self, saved: _Saved, j: int, prop: int, value: float, t: float, what: str) -> None:
        saved.values.append(("link", j, prop, en.getlinkvalue(self.ph, j, prop)))
        call(en.setlinkvalue, self.ph, j, prop, value, what=what, at=t)

    def _set_node(self, saved: _Saved, i: int, prop: int, value: float, t: float, what: str) -> None:
        saved.values.append(("node", i, prop, en.getnodevalue(self.ph, i, prop)))
        call(en.setnodevalue, self.ph, i, prop, value, what=what, at=t)

    def _link_controls(self, j: int) -> list[int]:
        out = []
        for c in range(1, en.getcount(self.ph, en.CONTROLCOUNT) + 1):
            ctype, link, *_ = en.getcontrol(self.ph, c)
            if link == j and en.getcontrolenabled(self.ph, c):
                out.append(c)
        return out

    # -- switching ---------------------------------------------------------------------------
    def update(self, t: float) -> bool:
        """Apply every on/off transition due at time ``t`` (s). Returns True if any happened."""
        changed = False
        for f in self.faults:
            want = is_active(f, t)
            if want != self.on[f.id]:
                (self._activate if want else self._deactivate)(f, t)
                self.on[f.id] = want
                self.events.append((t, f.id, "on" if want else "off"))
                changed = True
        return changed

    def _activate(self, f: PlantFault, t: float) -> None:
        s = _Saved()
        what = f"switching on fault '{f.id}' ({f.type})"
        if isinstance(f, PipeBreak):
            j = self.net.link_index(f.link) + 1
            self._set_link(s, j, en.STATUS, en.CLOSED, t, what)
            if f.outflow is not None:
                node = f.outflow.node or self.net.link_ends(f.link)[0]
                i = self.net.node_index(node) + 1
                self._set_node(s, i, en.EMITTER, f.outflow.coefficient, t, what)
        elif isinstance(f, PipeLeak):
            node = f.node or self.net.link_ends(f.link)[1]
            i = self.net.node_index(node) + 1
            base = en.getnodevalue(self.ph, i, en.EMITTER)
            self._set_node(s, i, en.EMITTER, base + f.coefficient, t, what)
        elif isinstance(f, ValveFault):
            j = self.net.link_index(f.link) + 1
            is_valve = self.net.link_type(f.link) == "valve"
            if f.status is not None:
                s.controls = self._link_controls(j)
                for c in s.controls:
                    en.setcontrolenabled(self.ph, c, 0)
                self._set_link(s, j, en.STATUS, en.OPEN if f.status == "open" else en.CLOSED, t, what)
            else:
                prop = en.SETTING if is_valve else en.MINORLOSS
                self._set_link(s, j, prop, float(f.setting), t, what)
        elif isinstance(f, PumpFailure):
            j = self.net.link_index(f.link) + 1
            s.controls = self._link_controls(j)
            for c in s.controls:
                en.setcontrolenabled(self.ph, c, 0)
            self._set_link(s, j, en.LINKPATTERN, 0, t, what)
            self._set_link(s, j, en.STATUS, en.CLOSED, t, what)
        self._saved[f.id] = s

    def _deactivate(self, f: PlantFault, t: float) -> None:
        s = self._saved.pop(f.id)
        what = f"repairing fault '{f.id}' ({f.type})"
        for kind, idx, prop, value in reversed(s.values):
            if kind == "link" and prop == en.STATUS and isinstance(f, ValveFault) and \
                    self.net.link_types[idx - 1] == "valve":
                # give the valve back its setting: that makes it active again
                call(en.setlinkvalue, self.ph, idx, en.SETTING,
                     en.getlinkvalue(self.ph, idx, en.INITSETTING), what=what, at=t)
                continue
            if kind == "link" and prop == en.STATUS:
                value = en.OPEN if value >= 1 else en.CLOSED
            fn = en.setlinkvalue if kind == "link" else en.setnodevalue
            call(fn, self.ph, idx, prop, value, what=what, at=t)
        for c in s.controls:
            en.setcontrolenabled(self.ph, c, 1)
