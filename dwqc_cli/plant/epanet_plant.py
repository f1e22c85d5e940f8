"""The plant: EPANET stepped in hydraulics and quality together, one control step at a time.

At control time t_k the plant has solved hydraulics and advanced quality to t_k; the
measurements are read there, the controller answers, and :meth:`EpanetPlant.step` applies the
booster values for [t_k, t_k+1), switches faults due on the way, and returns the measurements at
t_k+1. Chlorine in mg/L, flows in the network's flow units, pressures in psi (US) or m (SI).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import epanet.toolkit as en

from dwqc_cli.config.models import (BoosterFailure, PipeBreak, PipeLeak, PumpFailure, Quality,
                                    Scenario, SensorFault, Uncertainty, ValveFault)
from dwqc_cli.errors import PlantError
from dwqc_cli.plant._toolkit import ArrayReader, call, open_project
from dwqc_cli.plant.faults import FaultSwitch, is_active
from dwqc_cli.plant.diagnosis import describe_hydraulic_state
from dwqc_cli.plant.network import Network, read_network
from dwqc_cli.plant.sensors import SensorFaults

_SOURCE_CODE = {"CONCEN": en.CONCEN, "MASS": en.MASS, "SETPOINT": en.SETPOINT,
                "FLOWPACED": en.FLOWPACED}
# EPANET 2.3's EN_SOURCEMASS is the cumulative mass added (mg) times 60 (measured: ratio
# 60.00006 against the injected dose times the volume through the node).
_SOURCEMASS_PER_MG = 60.0


@dataclass(frozen=True)
class Measurements:
    """What the plant shows at ``time_s``.

    ``chlorine`` is what the monitored-node sensors read (sensor faults applied, NaN on
    dropout); ``chlorine_true`` the plant's value there. ``node_quality``, ``pressure`` (measured),
    ``head``, ``demand`` are per node; ``flow`` (measured), ``velocity``, ``status`` per link.
    ``injection`` is what each booster actually applied over the step that ended here."""

    time_s: float
    chlorine: np.ndarray
    chlorine_true: np.ndarray
    node_quality: np.ndarray
    pressure: np.ndarray
    pressure_true: np.ndarray
    head: np.ndarray
    demand: np.ndarray
    flow: np.ndarray
    flow_true: np.ndarray
    velocity: np.ndarray
    status: np.ndarray
    injection: np.ndarray


def apply_demand_model(ph: Any, hydraulics: Any) -> None:
    """Set EPANET's demand model from a scenario's ``hydraulics`` section
    (:class:`~dwqc_cli.config.models.HydraulicsSettings`); DDA leaves the .inp as it is."""
    if hydraulics is None or hydraulics.demand_model != "PDA":
        return
    call(en.setdemandmodel, ph, en.PDA, float(hydraulics.minimum_pressure),
         float(hydraulics.required_pressure), float(hydraulics.pressure_exponent),
         what="setting the pressure-driven demand model")


def apply_quality(ph: Any, net: Network, quality: Quality | None, boosters_present: bool) -> None:
    """Set up chlorine in an open project from a scenario's ``quality`` section."""
    if quality is None:
        if net.quality_type != en.CHEM and boosters_present:
            call(en.setqualtype, ph, en.CHEM, "Chlorine", "mg/L", "", what="setting up chlorine")
        return
    call(en.setqualtype, ph, en.CHEM, "Chlorine", "mg/L", "", what="setting up chlorine")
    pipes = [j for j, t in enumerate(net.link_types) if t == "pipe"]
    for j in pipes:
        if quality.bulk_coeff is not None:
            en.setlinkvalue(ph, j + 1, en.KBULK, quality.bulk_coeff)
        if quality.wall_coeff is not None:
            en.setlinkvalue(ph, j + 1, en.KWALL, quality.wall_coeff)
    tank_k = quality.tank_bulk_coeff if quality.tank_bulk_coeff is not None else quality.bulk_coeff
    if tank_k is not None:
        for i, t in enumerate(net.node_types):
            if t == "tank":
                en.setnodevalue(ph, i + 1, en.TANK_KBULK, tank_k)
    if isinstance(quality.initial, (int, float)):
        for i in range(net.n_nodes):
            en.setnodevalue(ph, i + 1, en.INITQUAL, float(quality.initial))
    elif isinstance(quality.initial, dict):
        for node, v in quality.initial.items():
            en.setnodevalue(ph, net.node_index(node) + 1, en.INITQUAL, float(v))
    if quality.tolerance is not None:
        en.setoption(ph, en.TOLERANCE, quality.tolerance)
    for src in quality.sources:
        i = net.node_index(src.node) + 1
        en.setnodevalue(ph, i, en.SOURCETYPE, _SOURCE_CODE[src.type])
        en.setnodevalue(ph, i, en.SOURCEPAT, 0)
        en.setnodevalue(ph, i, en.SOURCEQUAL, src.value)


def align_time_steps(ph: Any, net: Network, duration_s: float, control_step_s: float) -> None:
    """Make EPANET's hydraulic steps land on every control time (only ever shortens them)."""
    call(en.settimeparam, ph, en.DURATION, int(round(duration_s)), what="setting the duration")
    dt = int(round(control_step_s))
    h = int(en.gettimeparam(ph, en.HYDSTEP))
    if h <= 0 or dt % h:
        call(en.settimeparam, ph, en.HYDSTEP, math.gcd(h, dt) if h > 0 else dt,
             what="aligning the hydraulic step")
    r = int(en.gettimeparam(ph, en.REPORTSTEP))
    if r <= 0 or dt % r:
        call(en.settimeparam, ph, en.REPORTSTEP, math.gcd(r, dt) if r > 0 else dt,
             what="aligning the report step")
        call(en.settimeparam, ph, en.REPORTSTART, 0, what="aligning the report start")
    if int(en.gettimeparam(ph, en.QUALSTEP)) > int(en.gettimeparam(ph, en.HYDSTEP)):
        call(en.settimeparam, ph, en.QUALSTEP, int(en.gettimeparam(ph, en.HYDSTEP)),
             what="aligning the quality step")


class Uncertain:
    """Plant-side uncertainty: per-pipe decay perturbation at start, junction demand noise
    redrawn every ``demand_period`` (uniform, relative half-widths, seeded)."""

    def __init__(self, ph: Any, net: Network, u: Uncertainty):
        self.ph, self.net, self.u = ph, net, u
        self.rng = np.random.default_rng(u.seed)
        self.junctions = [i for i, t in enumerate(net.node_types) if t == "junction"]
        self.base = np.array([en.getnodevalue(ph, i + 1, en.BASEDEMAND) for i in self.junctions])
        self._period = -1
        if u.bulk > 0 or u.wall > 0:
            for j, t in enumerate(net.link_types):
                if t != "pipe":
                    continue
                if u.bulk > 0:
                    kb = en.getlinkvalue(ph, j + 1, en.KBULK)
                    en.setlinkvalue(ph, j + 1, en.KBULK, kb * (1 + self.rng.uniform(-u.bulk, u.bulk)))
                if u.wall > 0:
                    kw = en.getlinkvalue(ph, j + 1, en.KWALL)
                    en.setlinkvalue(ph, j + 1, en.KWALL, kw * (1 + self.rng.uniform(-u.wall, u.wall)))

    def update(self, t: float) -> None:
        if self.u.demand <= 0:
            return
        period = int(t // self.u.demand_period)
        if period == self._period:
            return
        self._period = period
        mult = 1 + self.rng.uniform(-self.u.demand, self.u.demand, size=len(self.junctions))
        for i, b, m in zip(self.junctions, self.base, mult):
            en.setnodevalue(self.ph, i + 1, en.BASEDEMAND, b * m)


class EpanetPlant:
    """Context manager over one EPANET project run in closed loop.

    ``drive_boosters`` False leaves the .inp's own sources alone (the uncontrolled baseline);
    True turns each scenario booster into a source of its type with no pattern whose strength
    the controller sets every control step; ``save_hydraulics``: see :mod:`.quality_run`."""

    def __init__(self, scenario: Scenario, network: Network | None = None, *,
                 drive_boosters: bool = True, record_warnings: bool = True,
                 save_hydraulics: bool = False):
        self.scenario = scenario
        self._save_hyd = save_hydraulics
        self.net = network or read_network(scenario.network)
        self.drive = drive_boosters and bool(scenario.boosters)
        self.dt = float(scenario.time.control_step)
        self.duration = float(scenario.time.duration if scenario.time.duration is not None
                              else self.net.duration_s)
        self.n_steps = int(round(self.duration / self.dt))
        self.warnings: list[str] = []
        self._record_warnings = record_warnings
        self._said, self._n_said, self._why = None, 0, None
        net = self.net
        self.booster_idx = np.array([net.node_index(b.node) for b in scenario.boosters], dtype=int)
        self.monitored_idx = np.array([net.node_index(m.node) for m in scenario.monitored], dtype=int)
        self.plant_faults = [f for f in scenario.faults
                             if isinstance(f, (PipeBreak, PipeLeak, ValveFault, PumpFailure))]
        self.booster_faults = [f for f in scenario.faults if isinstance(f, BoosterFailure)]
        sensor = [f for f in scenario.faults if isinstance(f, SensorFault)]
        mon_pos = {m.node: k for k, m in enumerate(scenario.monitored)}
        index = {}
        for f in sensor:
            if f.variable == "chlorine":
                index[f.id] = mon_pos[f.node] if f.node in mon_pos else -1
            elif f.variable == "pressure":
                index[f.id] = net.node_index(f.node)
            else:
                index[f.id] = net.link_index(f.link)
        self._chlorine_sensor_on_unmonitored = [f.id for f in sensor
                                                if f.variable == "chlorine" and index[f.id] < 0]
        self.sensors = SensorFaults([f for f in sensor if index[f.id] >= 0], index)
        self._ctx = None
        self.ph = None
        self.t = 0.0
        self.k = 0
        self.u = np.array([self._initial_value(b) for b in scenario.boosters], dtype=float)
        self._injection = self.u.copy()
        self.finished = False

    def _initial_value(self, b) -> float:
        if b.initial is not None:
            return float(b.initial)
        src = self.net.sources.get(b.node)
        if src is not None:
            return float(min(max(src[1], b.u_min), b.u_max))
        return float(b.u_min)

    # -- context -----------------------------------------------------------------------------
    def __enter__(self) -> "EpanetPlant":
        self._ctx = open_project(self.net.path)
        self.ph = self._ctx.__enter__()
        try:
            self._setup()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.ph is not None:
            for fn in (en.closeQ, en.closeH):
                try:
                    fn(self.ph)
                except Exception:  # noqa: BLE001
                    pass
        if self._ctx is not None:
            self._ctx.__exit__(*exc)
        self._ctx = None
        self.ph = None

    def _setup(self) -> None:
        ph, net, sc = self.ph, self.net, self.scenario
        align_time_steps(ph, net, self.duration, self.dt)
        apply_quality(ph, net, sc.quality, bool(sc.boosters))
        apply_demand_model(ph, sc.hydraulics)
        if self.drive:
            for b, i, u in zip(sc.boosters, self.booster_idx, self.u):
                i = int(i)
                en.setnodevalue(ph, i + 1, en.SOURCETYPE, _SOURCE_CODE[b.type])
                en.setnodevalue(ph, i + 1, en.SOURCEPAT, 0)
                en.setnodevalue(ph, i + 1, en.SOURCEQUAL, float(u))
        self.uncertain = Uncertain(ph, net, sc.uncertainty)
        self.switch = FaultSwitch(ph, net, self.plant_faults)
        self._u_lo = np.array([b.u_min for b in sc.boosters], dtype=float)
        self._u_hi = np.array([b.u_max for b in sc.boosters], dtype=float)
        self._nodes = ArrayReader(ph, net.n_nodes, nodes=True)
        self._links = ArrayReader(ph, net.n_links, nodes=False)
        self._pstep = float(en.gettimeparam(ph, en.PATTERNSTEP)) or 3600.0
        self._pstart = float(en.gettimeparam(ph, en.PATTERNSTART))
        self._demand_noise = sc.uncertainty.demand > 0
        self._inp_sources = []
        for i in self.booster_idx:
            src = net.sources.get(net.node_ids[i])
            if src is None:
                self._inp_sources.append((0.0, None))
                continue
            pat = src[2]
            factors = None
            if pat > 0:
                factors = [en.getpatternvalue(ph, pat, p + 1)
                           for p in range(en.getpatternlen(ph, pat))]
            self._inp_sources.append((src[1], factors))
        self._open_solvers()

    def _open_solvers(self) -> None:
        """Open the solvers (``save_hydraulics``: keep the hydraulics; initQ's flag decides)."""
        call(en.openH, self.ph, what="opening hydraulics")
        call(en.initH, self.ph, int(self._save_hyd), what="initialising hydraulics")
        call(en.openQ, self.ph, what="opening water quality")
        call(en.initQ, self.ph, int(self._save_hyd), what="initialising water quality")

    # -- stepping ----------------------------------------------------------------------------
    def _solve_at(self, t: float) -> float:
        """Switch what is due at ``t``, then solve hydraulics and quality there. (EPANET's
        warnings, e.g. an unbalanced system, come through ``warnings.warn`` from the toolkit:
        the callers collect them once per control step, :meth:`_epanet_warnings`; a toolkit
        that raises them instead is recorded here.)"""
        if self.switch.faults:
            self.switch.update(t)
        if self._demand_noise:
            self.uncertain.update(t)
        tt = t
        try:
            tt = en.runH(self.ph)
        except Warning as exc:           # toolkits that raise them
            self._note_warnings([exc], t, t)
        except Exception as exc:  # noqa: BLE001
            raise PlantError(
                f"EPANET cannot solve the hydraulics at t={t:g} s ({t / 3600:.2f} h): {exc}; "
                f"active faults: {', '.join(self.active_faults(t)) or 'none'}",
                fix="check the faults active then (a closed pipe may isolate demand)") from None
        said = self._said
        if said is not None and len(said) > self._n_said:
            # this solve warned: say what about while its state is still there (once a step)
            self._n_said = len(said)
            if self._why is None:
                self._why = (t, describe_hydraulic_state(
                    self.ph, self.net, self._nodes(en.PRESSURE), self._nodes(en.DEMAND)))
        try:
            en.runQ(self.ph)
        except Warning:
            pass
        except Exception as exc:  # noqa: BLE001
            raise PlantError(f"EPANET water quality failed at t={t:g} s: {exc}") from None
        return float(tt)

    def _epanet_warnings(self):
        """Collect what the toolkit warns (turning those warnings into errors breaks its
        wrapper) around a stretch of EPANET calls, once per control step: recorded with the
        times and active faults by :meth:`_note_warnings`, never printed per hydraulic step."""
        return warnings.catch_warnings(record=True)

    def _watch(self, said: list | None) -> None:
        """Count the warnings of ``said`` (the list a catch_warnings block records into) so
        that :meth:`_solve_at` notices which solve warned; None stops watching."""
        self._said, self._n_said, self._why = said, 0 if said is None else len(said), None

    def _note_warnings(self, said: list, t0: float, t1: float) -> None:
        why, self._why = self._why, None
        if not said or not self._record_warnings or len(self.warnings) >= 200:
            return
        msg = getattr(said[0], "message", said[0])
        when = f"t={t1:g} s" if t1 <= t0 else f"t={t0:g}-{t1:g} s"
        what = (f"at t={why[0]:g} s ({why[0] / 3600:.2f} h) {why[1]}" if why and why[1]
                else "nothing in the solved state explains it (possibly a disconnected part "
                     "of the network or a valve that cannot meet its setting)")
        self.warnings.append(f"hydraulics at {when}: EPANET warning ({msg})"
                             + (f" x{len(said)}" if len(said) > 1 else "")
                             + f": {what}; active faults: "
                             + f"{', '.join(self.active_faults(t1)) or 'none'}")

    def active_faults(self, t: float) -> list[str]:
        return [f.id for f in self.scenario.faults if is_active(f, t)]

    def reset(self) -> Measurements:
        """Solve t = 0 and return the first measurements."""
        with self._epanet_warnings() as said:
            warnings.simplefilter("always")
            self._watch(said)
            self.t = self._solve_at(0.0)
            self._said = None
        self._note_warnings(said, 0.0, 0.0)
        self.k = 0
        return self._measure()

    def _booster_values(self, u: np.ndarray | None) -> np.ndarray:
        if u is None:
            return self.u
        u = np.asarray(u, dtype=float)
        if u.shape != self.u.shape:
            raise PlantError(f"controller returned {u.shape[0] if u.ndim else 1} booster values, "
                             f"the scenario has {self.u.shape[0]}")
        # NaN -> 0, then the bounds (np.nan_to_num and np.clip were most of this per-step
        # call's time on a handful of boosters)
        u = np.minimum(np.maximum(np.where(np.isnan(u), 0.0, u), self._u_lo), self._u_hi)
        for f in self.booster_faults:
            if is_active(f, self.t):
                k = self.scenario.booster_ids.index(f.node)
                u[k] = 0.0 if f.mode == "off" else (f.value if f.value is not None else self.u[k])
        return u

    def step(self, u: np.ndarray | None = None) -> Measurements:
        """Apply booster values ``u`` (mg/L; MASS: mg/min) from now to the next control time,
        advance EPANET there and return the measurements. ``u`` None keeps the last values (or
        the .inp's sources when the plant does not drive the boosters)."""
        self._advance(u)
        return self._measure()

    def step_quality(self, u: np.ndarray | None = None) -> np.ndarray:
        """:meth:`step` without the measurements: the true chlorine at every node (mg/L)
        after the step; what identification experiments read (reading and corrupting every
        other quantity was a fifth of their plant time)."""
        self._advance(u)
        return self._nodes(en.QUALITY)

    def _advance(self, u: np.ndarray | None) -> None:
        if self.finished:
            raise PlantError("the run has already reached its duration")
        if self.drive:
            u = self._booster_values(u)
            changed = np.nonzero(u != self.u)[0]
            for k in changed:
                call(en.setnodevalue, self.ph, int(self.booster_idx[k]) + 1, en.SOURCEQUAL,
                     float(u[k]), what=f"setting booster {self.scenario.boosters[k].node}", at=self.t)
            self.u = u
            self._injection = u.copy()
        else:
            self._injection = self._inp_source_values()
        t0 = self.t
        with self._epanet_warnings() as said:
            warnings.simplefilter("always")
            self._watch(said)
            try:
                self._advance_to((self.k + 1) * self.dt)
            finally:
                self._said = None
        self._note_warnings(said, t0, self.t)
        self.k += 1
        if self.k >= self.n_steps:
            self.finished = True

    def _advance_to(self, target: float) -> None:
        """EPANET's hydraulic and quality steps from now to ``target`` s."""
        while True:
            try:
                tstep = self._next_step()
            except Exception as exc:  # noqa: BLE001
                raise PlantError(f"EPANET failed advancing from t={self.t:g} s: {exc}") from None
            if not tstep or tstep <= 0:
                self.finished = True
                if self.t < self.duration - 1e-6:
                    stop = en.getoption(self.ph, en.UNBALANCED) < 0
                    raise PlantError(
                        f"EPANET stopped the hydraulics at t={self.t:g} s ({self.t / 3600:.2f} h), "
                        f"before the run's end at {self.duration / 3600:g} h: "
                        + (f"the network did not balance and {self.net.path.name} says "
                           "UNBALANCED STOP" if stop else "the hydraulics ended early"),
                        fix="fix the network, or set [OPTIONS] UNBALANCED CONTINUE 10 in the .inp "
                            "to let EPANET go on with an unconverged step")
                break
            t_new = self.t + float(tstep)
            self.t = self._solve_at(t_new)
            if self.t >= target - 1e-6:
                break

    def _next_step(self) -> float:
        tstep, _ = en.nextH(self.ph), en.nextQ(self.ph)
        return tstep

    def _inp_source_values(self) -> np.ndarray:
        """The .inp's own source strengths at the boosters now (strength x pattern factor)."""
        period = int((self.t + self._pstart) // self._pstep)
        return np.array([s * (f[period % len(f)] if f is not None else 1.0)
                         for s, f in self._inp_sources])

    def _measure(self) -> Measurements:
        t = self.t
        q = self._nodes(en.QUALITY)
        p = self._nodes(en.PRESSURE)
        flow = self._links(en.FLOW)
        chl_true = q[self.monitored_idx]
        if self.k == 0 and not self.drive:
            self._injection = self._inp_source_values()
        return Measurements(
            time_s=t, chlorine=self.sensors.apply(t, "chlorine", chl_true), chlorine_true=chl_true,
            node_quality=q, pressure=self.sensors.apply(t, "pressure", p), pressure_true=p,
            head=self._nodes(en.HEAD), demand=self._nodes(en.DEMAND),
            flow=self.sensors.apply(t, "flow", flow), flow_true=flow,
            velocity=self._links(en.VELOCITY), status=self._links(en.STATUS),
            injection=self._injection.copy())

    def injected_mass_kg(self) -> np.ndarray:
        """Chlorine mass each booster has added so far, kg (from EPANET's SOURCEMASS)."""
        out = np.zeros(len(self.booster_idx))
        for k, i in enumerate(self.booster_idx):
            if self.drive or self.net.node_ids[i] in self.net.sources:
                out[k] = en.getnodevalue(self.ph, int(i) + 1, en.SOURCEMASS) / _SOURCEMASS_PER_MG / 1e6
        return out


def plain_epanet_quality(inp: str | Path, node_ids: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Reference run: ``solveH`` then the quality solver stepped alone, nothing changed.
    Returns (times s, chlorine mg/L at ``node_ids`` per reporting time); used by tests and
    benchmarks to check that the closed loop with ``controller: none`` is EPANET itself."""
    with open_project(inp) as ph:
        idx = [en.getnodeindex(ph, n) for n in node_ids]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            en.solveH(ph)
            en.openQ(ph)
            en.initQ(ph, 0)
            times, rows = [], []
            while True:
                t = en.runQ(ph)
                times.append(t)
                rows.append([en.getnodevalue(ph, i, en.QUALITY) for i in idx])
                if en.nextQ(ph) <= 0:
                    break
            en.closeQ(ph)
    return np.array(times, dtype=float), np.array(rows)


def plain_epanet_run_seconds(inp: str | Path) -> float:
    """Wall time of a plain stepwise EPANET hydraulics+quality run of ``inp`` (benchmarks)."""
    import time
    with open_project(inp) as ph:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            en.openH(ph); en.initH(ph, 0); en.openQ(ph); en.initQ(ph, 0)
            while True:
                en.runH(ph); en.runQ(ph)
                ts = en.nextH(ph); en.nextQ(ph)
                if ts <= 0:
                    break
            en.closeQ(ph); en.closeH(ph)
        return time.perf_counter() - t0
