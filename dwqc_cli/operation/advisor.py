"""``dwqc_cli.Advisor``: one control step of a scenario's controller on real measurements.

    adv = Advisor("scenarios/normal.yaml", "state/")
    sp = adv.step("2025-05-01T10:05:00", "scada/latest.csv")   # -> SetPoints
    sp.values, sp.sources, sp.audit

Each call validates the newest readings (:mod:`~dwqc_cli.operation.validate`), steps the
controller the pipeline builds for the scenario (:func:`dwqc_cli.pipeline.controller_inputs`,
:func:`dwqc_cli.control.build_controller`) with them and commits the step to the state
directory (:mod:`~dwqc_cli.operation.state`) before it answers. The controller is never
stored: a new process rebuilds it by replaying the committed steps' inputs, and checks that
each replayed step gives the set-points it gave then, bit for bit. An Advisor that has made
the last committed step keeps its controller in memory and replays nothing.

Steps are the scenario's control steps counted from the state's start (``start``, else the
first call's time): step k is t_k = k x control_step after it. A call for a step already
committed answers what was answered then (idempotent); a call past the next step first
computes the steps in between from the readings the file has for them (named ``gap``).

Per booster the emitted set-point is the controller's (``controller``), clipped into the
booster's bounds (``clipped``), the last one held (``hold``: the controller failed or gave no
number) or the booster's constant dose (``constant``: none of the monitored nodes it controls
had a valid reading for ``fallback_after_s``). Units: set-points in mg/L (MASS boosters
mg/min), times in s since the start unless given as clock times.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dwqc_cli.config.units import clock_hm, parse_seconds
from dwqc_cli.errors import DwqcError
from dwqc_cli.operation.measurements import (MeasurementError, parse_time, read_table, tidy,
                                             with_epoch)
from dwqc_cli.operation.state import StateError, StateStore
from dwqc_cli.operation.validate import TIME_TOL_S, Limits, Sensors, assess

FALLBACK_AFTER_S = 3600.0     # no valid reading at a booster's nodes this long: constant dose
STUCK_AFTER_S = 3600.0        # a chlorine sensor at one value this long: stuck


@dataclass(frozen=True)
class SetPoints:
    """The booster set-points of one step (scenario booster order).

    ``values``: mg/L (MASS boosters mg/min) to apply from ``time_s`` (s since the start;
    ``clock``: the same as an ISO clock time, or None) for one control step; ``sources``: per
    booster controller / clipped / hold / constant; ``audit``: the step's audit record
    (inputs seen, state, decision, fallbacks, anomalies); ``repeat``: the step had been
    computed before (this is what was answered then)."""

    step: int
    time_s: float
    clock: str | None
    boosters: tuple[str, ...]
    values: np.ndarray
    units: tuple[str, ...]
    sources: tuple[str, ...]
    audit: dict
    repeat: bool = False

    def frame(self) -> pd.DataFrame:
        """One row per booster: time, element, quantity (``setpoint``), value, unit, source."""
        t = self.clock if self.clock is not None else self.time_s
        return pd.DataFrame({"time": [t] * len(self.boosters), "element": list(self.boosters),
                             "quantity": "setpoint", "value": self.values.astype(float),
                             "unit": list(self.units), "source": list(self.sources)})

    def write(self, path: str | Path) -> Path:
        """Write the set-points atomically: CSV (``.csv``) or JSON (else), with the audit."""
        import json
        from dwqc_cli.io.atomic import atomic_write_text
        from dwqc_cli.operation.state import clean
        p = Path(path)
        if p.suffix.lower() == ".csv":
            return atomic_write_text(p, self.frame().to_csv(index=False))
        doc = {"time": self.clock if self.clock is not None else self.time_s,
               "time_s": self.time_s, "step": self.step,
               "setpoints": self.frame().to_dict(orient="records"), "audit": self.audit}
        return atomic_write_text(p, json.dumps(clean(doc), indent=1) + "\n")

    def audit_line(self) -> str:
        """The audit record as one line of text."""
        return audit_text(self.audit)


def audit_text(a: dict) -> str:
    """One line: when, inputs seen, state, decision, fallbacks, anomalies."""
    seen = a.get("inputs_seen", {})
    parts = [f"advise {a.get('time')} (step {a.get('step')}{', repeat' if a.get('repeat') else ''})",
             "inputs: " + ", ".join(f"{k} {v}" for k, v in seen.items())]
    st = a.get("state") or {}
    if st.get("known_faults") is not None:
        parts.append("faults known: " + (", ".join(st["known_faults"]) or "none"))
    if st.get("zones"):
        parts.append("zones: " + ", ".join(f"{z} {s}" for z, s in st["zones"].items()))
    parts.append("set-points: " + " ".join(f"{b}={v:.4f}" for b, v in a.get("decision", {}).items()))
    fb = a.get("fallbacks") or {}
    parts.append("fallbacks: " + (", ".join(f"{b} {w}" for b, w in fb.items()) or "none"))
    an = a.get("anomalies") or []
    parts.append("anomalies: " + (", ".join(
        f"{x['kind']} {x['n']} ({' '.join(x['elements'][:6])}"
        f"{' ...' if len(x['elements']) > 6 else ''})" for x in an) or "none"))
    return "; ".join(parts)


def _as_frame(measurements: Any) -> tuple[pd.DataFrame, str]:
    """(raw rows, where they came from) of a path, a DataFrame, a list of dicts or None."""
    if measurements is None:
        return pd.DataFrame(columns=["time", "element", "quantity", "value", "unit"]), "none"
    if isinstance(measurements, (str, Path)):
        return read_table(measurements), str(measurements)
    df = measurements if isinstance(measurements, pd.DataFrame) else pd.DataFrame(list(measurements))
    for c in ("time", "element", "quantity", "value"):
        if c not in df.columns:
            raise MeasurementError(f"no column {c}", field=c,
                                   fix="one row per reading: time, element, quantity, value, unit")
    if "unit" not in df.columns:
        df = df.assign(unit="")
    return df[["time", "element", "quantity", "value", "unit"]].reset_index(drop=True), "frame"


class Advisor:
    """The scenario's controller on live measurements, its state in ``state_dir``.

    Parameters
    ----------
    scenario : path or LoadedScenario
        The scenario (its controller, boosters, monitored nodes and control step).
    state_dir : path
        The state directory (new, empty, or one an Advisor of this scenario made).
    overrides : mapping, optional
        Dotted scenario keys -> values, as for :func:`dwqc_cli.run`.
    start : str or float, optional
        Clock time (ISO 8601) of step 0 for a new state; default the first call's time.
    max_age_s : float, optional
        A reading older than this at its step is stale (s; default half a control step).
    stuck_after_s, fallback_after_s : float
        Stuck-sensor and constant-dose fallback times (s).
    lock_timeout_s : float
        How long a call waits for another call on the same directory (s).
    """

    def __init__(self, scenario, state_dir: str | Path, *, overrides=None, start=None,
                 max_age_s: float | None = None, stuck_after_s: float = STUCK_AFTER_S,
                 fallback_after_s: float = FALLBACK_AFTER_S, lock_timeout_s: float = 120.0):
        from dwqc_cli.pipeline import load_checked
        self.loaded, self.net = load_checked(scenario, overrides)
        sc = self.loaded.scenario
        self.dt = float(sc.time.control_step)
        dur = sc.time.duration if sc.time.duration is not None else self.net.duration_s
        self.n_steps = int(round(float(dur) / self.dt))
        self.start = start
        self.max_age_s = float(max_age_s) if max_age_s is not None else self.dt / 2
        self.stuck_after_s, self.fallback_after_s = float(stuck_after_s), float(fallback_after_s)
        self.lock_timeout_s = float(lock_timeout_s)
        ident = {"scenario": self.loaded.name, "control_step_s": self.dt,
                 "scenario_sha256": hashlib.sha256(sc.model_dump_json().encode()).hexdigest(),
                 "inp_sha256": self.net.sha256}
        self.store = StateStore(state_dir, ident)
        self.sensors = Sensors(sc, self.net)
        self._inputs = None
        self._ctrl, self._consumed, self._chain = None, -1, None

    # -- set-up (once per Advisor) -------------------------------------------------------
    def _setup(self) -> None:
        if self._inputs is not None:
            return
        from dwqc_cli.planning.values import initial_values
        from dwqc_cli.pipeline import controller_inputs, predicted_hydraulics
        sc, net = self.loaded.scenario, self.net
        self._inputs = controller_inputs(self.loaded, net)
        self._predicted = self._inputs.predicted or predicted_hydraulics(self.loaded, net)
        self.u0 = initial_values(sc, net)
        normal = self._inputs.normal
        mon = set(sc.monitored_ids)
        self._controls = {b: [n for n in (normal.controls.get(b, []) if normal else mon)
                              if n in mon] for b in sc.booster_ids}
        tops = [b.u_max for b in sc.boosters if b.type != "MASS"] + [sc.band.high]
        tops += [float(v[1]) for v in net.sources.values() if v[0] != "MASS"]
        tops += [float(np.nanmax(net.initial_quality))] if net.n_nodes else []
        if sc.quality is not None:
            tops += [s.value for s in sc.quality.sources if s.type != "MASS"]
        qmax = max(float(np.nanmax(np.abs(r.flow))) for r in self._predicted.values())
        self.limits = Limits(chlorine_max_mg_L=2.0 * max(tops) + 0.5,
                             flow_max=10.0 * max(qmax, 1e-6),
                             u_lo=np.array([b.u_min for b in sc.boosters], float),
                             u_hi=np.array([b.u_max for b in sc.boosters], float),
                             max_age_s=self.max_age_s, stuck_after_s=self.stuck_after_s)
        self._booster_idx = np.array([net.node_index(b) for b in sc.booster_ids], dtype=np.int64)

    def _new_controller(self):
        from dwqc_cli.control import build_controller
        return build_controller(self.loaded.scenario, self.net, self._inputs)

    # -- the controller's view -----------------------------------------------------------
    def _measurements(self, t: float, fed: dict):
        from dwqc_cli.plant import Measurements
        net = self.net
        arr = lambda xs: np.array([np.nan if x is None else x for x in xs], dtype=float)  # noqa: E731
        nq = np.full(net.n_nodes, np.nan)
        nq[self._booster_idx] = arr(fed["outlet"])
        nan_n, nan_l = np.full(net.n_nodes, np.nan), np.full(net.n_links, np.nan)
        flow = arr(fed["flow"])
        chl = arr(fed["chlorine"])
        return Measurements(time_s=float(t), chlorine=chl, chlorine_true=np.full_like(chl, np.nan),
                            node_quality=nq, pressure=nan_n, pressure_true=nan_n, head=nan_n,
                            demand=nan_n, flow=flow, flow_true=flow, velocity=nan_l,
                            status=arr(fed["status"]), injection=arr(fed["injection"]))

    def _call(self, ctrl, t: float, fed: dict) -> tuple[list | None, str | None]:
        """The controller's answer (list, or None and why it failed)."""
        try:
            u = ctrl.make_step(float(t), self._measurements(t, fed))
        except Exception as exc:  # noqa: BLE001  (named in the audit; the boosters hold)
            return None, f"{type(exc).__name__}: {exc}"[:300]
        if u is None:
            return None, "the controller sets no boosters"
        return [float(x) for x in np.asarray(u, dtype=float)], None

    def _controller(self, steps: list[dict], head: dict | None):
        """The controller after ``steps``: this Advisor's own when it made the last of them,
        else a new one with every committed step replayed (and checked)."""
        if (self._ctrl is not None and self._consumed == len(steps)
                and self._chain == (head or {}).get("last_sha256")):
            return self._ctrl
        ctrl = self._new_controller()
        for body in steps:
            u, err = self._call(ctrl, body["time_s"], body["inputs"])
            if not _same(u, body["controller_u"]) or err != body.get("controller_error"):
                raise StateError(
                    f"replaying step {body['step']} ({clock_hm(body['time_s'])}) gives other "
                    "set-points than it gave then (the scenario's models, its caches or dwqc "
                    "changed since)", file=str(self.store.root),
                    fix="start a new --state directory")
        self._ctrl = ctrl
        return ctrl

    def _known(self, ctrl) -> frozenset:
        sup = getattr(ctrl, "supervisor", None)
        return frozenset(getattr(sup, "known", frozenset()) or frozenset())

    def _state_of(self, ctrl) -> dict:
        c = self.loaded.scenario.controller
        out: dict = {"controller": c.type + (f"/{c.mode}" if getattr(c, "mode", None) else "")}
        sup = getattr(ctrl, "supervisor", None)
        if sup is not None:
            out["known_faults"] = sorted(sup.known)
            rows = sup.rows[-len(sup.zones):] if sup.zones else []
            out["zones"] = {r["zone"]: f"{r['state']}/{r['phase']}"
                            + (f" omega {r['omega']:.2f}" if r["phase"] == "blend" else "")
                            for r in rows}
            out["rows"] = [{k: r[k] for k in ("zone", "state", "phase", "omega", "faults")}
                           for r in rows]
        bias = getattr(ctrl, "bias", None)
        if bias is not None:
            out["bias_max_abs_mg_L"] = float(np.max(np.abs(bias))) if np.size(bias) else 0.0
        return out

    # -- one step ------------------------------------------------------------------------
    def _fed(self, ctrl, t: float, inp, last: list) -> tuple[dict, int]:
        """The controller's inputs (plain lists) and how many flows are predicted ones."""
        known = self._known(ctrl)
        rec = self._predicted.get(known) or self._predicted[frozenset()]
        i = rec.at(t)
        pf, ps = rec.flow[i], rec.status[i]
        flow, status, n_pred = [], [], 0
        for j, (q, s) in enumerate(zip(inp.flow, inp.status)):
            st = float(ps[j]) if s is None else s
            if q is None:
                q, n_pred = (0.0 if st == 0 else float(pf[j])), n_pred + 1
            flow.append(q)
            status.append(st)
        inj = [last[b] if v is None else v for b, v in enumerate(inp.injection)]
        return {"chlorine": inp.chlorine, "outlet": inp.outlet, "injection": inj,
                "flow": flow, "status": status}, n_pred

    def _decide(self, u, err, last: list, tracker: dict, t: float) -> tuple[list, list]:
        lim = self.limits
        out, src = list(last), ["hold"] * len(last)
        for b in range(len(last)):
            if u is None or not math.isfinite(u[b]):
                continue
            v = min(max(u[b], float(lim.u_lo[b])), float(lim.u_hi[b]))
            out[b], src[b] = v, "controller" if v == u[b] else "clipped"
        for b, bid in enumerate(self.loaded.scenario.booster_ids):
            nodes = self._controls.get(bid) or []
            valid = [tracker.get(f"chlorine|{n}", {}).get("valid", 0.0) for n in nodes]
            if nodes and all(t - v >= self.fallback_after_s for v in valid):
                out[b], src[b] = float(self.u0[b]), "constant"
        return out, src

    def _compute(self, ctrl, k: int, df: pd.DataFrame, prev: dict | None, gap: bool) -> dict:
        t = k * self.dt
        inp, anomalies, tracker = assess(df, t, prev["time_s"] if prev else None,
                                         prev["tracker"] if prev else {}, self.sensors,
                                         self.limits)
        last = prev["setpoints"] if prev else [float(x) for x in self.u0]
        fed, n_pred = self._fed(ctrl, t, inp, last)
        u, err = self._call(ctrl, t, fed)
        emitted, sources = self._decide(u, err, last, tracker, t)
        if gap:
            anomalies = [{"kind": "gap", "n": 1, "elements": [],
                          "detail": f"no call for {clock_hm(t)}: computed from the readings "
                                    "the next call brought"}] + anomalies
        nm = len(inp.chlorine)
        seen = {"chlorine": f"{sum(x is not None for x in inp.chlorine)}/{nm}",
                "flows": f"{len(inp.flow) - n_pred}/{len(inp.flow)}",
                "levels": len(inp.level), "rows": int(len(df))}
        return {"step": k, "time_s": t, "inputs": fed, "controller_u": u,
                "controller_error": err, "setpoints": emitted, "sources": sources,
                "anomalies": anomalies, "tracker": tracker, "state": self._state_of(ctrl),
                "seen": seen, "levels": inp.level, "gap": gap}

    def _audit(self, body: dict, epoch: pd.Timestamp | None, repeat: bool) -> dict:
        sc = self.loaded.scenario
        fb = {b: s for b, s in zip(sc.booster_ids, body["sources"]) if s != "controller"}
        if body.get("controller_error") and fb:
            fb = {b: f"{s} ({body['controller_error']})" for b, s in fb.items()}
        return {"time": _clock(epoch, body["time_s"]) or body["time_s"],
                "time_s": body["time_s"], "step": body["step"], "repeat": repeat,
                "inputs_seen": body["seen"], "state": {k: v for k, v in body["state"].items()
                                                       if k != "rows"},
                "decision": dict(zip(sc.booster_ids, body["setpoints"])), "fallbacks": fb,
                "anomalies": body["anomalies"]}

    def _setpoints(self, body: dict, epoch, repeat: bool) -> SetPoints:
        sc = self.loaded.scenario
        return SetPoints(step=body["step"], time_s=body["time_s"],
                         clock=_clock(epoch, body["time_s"]), boosters=tuple(sc.booster_ids),
                         values=np.array(body["setpoints"], dtype=float),
                         units=tuple("mg/min" if b.type == "MASS" else "mg/L"
                                     for b in sc.boosters),
                         sources=tuple(body["sources"]), audit=self._audit(body, epoch, repeat),
                         repeat=repeat)

    def step(self, time=None, measurements=None) -> SetPoints:
        """Set-points for the control step at ``time`` from the readings ``measurements``.

        Parameters
        ----------
        time : str, float, pandas.Timestamp or None
            The step's clock time (ISO 8601), or seconds since the start; None: the newest
            reading's time (floored to the control grid).
        measurements : path, DataFrame, list of dicts or None
            Readings (time, element, quantity, value, unit), see
            :mod:`dwqc_cli.operation.measurements`.

        Returns
        -------
        SetPoints
            The boosters' set-points for [t_k, t_k + control_step), with the audit record.
        """
        raw, where = _as_frame(measurements)
        with self.store.locked(self.lock_timeout_s):
            head = self.store.head()
            steps = self.store.steps(head)
            epoch = pd.Timestamp(head["epoch"]) if head and head.get("epoch") else None
            df = tidy(raw, epoch, self.net.flow_units, self.net.flow_units in _SI)
            if head is None:
                epoch = self._epoch(time, df)
                head = self.store.new_head(epoch.isoformat() if epoch is not None else None)
            if epoch is not None:
                df = with_epoch(df, epoch)
            elif df["clock"].notna().any():
                raise MeasurementError("clock times, but this state counts seconds since its "
                                       "start", file=where, field="time",
                                       fix="give times as seconds since the start")
            k = self._step_of(time, df, epoch, steps)
            if k < len(steps):
                sp = self._setpoints(steps[k], epoch, repeat=True)
                self.store.append_audit(sp.audit)
                return sp
            self._setup()
            ctrl = self._controller(steps, head if steps else None)
            for j in range(len(steps), k + 1):
                self._consumed = -1          # the controller is ahead of the log until commit
                body = self._compute(ctrl, j, df, steps[-1] if steps else None, gap=j < k)
                head = self.store.commit(head, body)
                steps.append(body)
                self._consumed, self._chain = len(steps), head["last_sha256"]
                self.store.append_audit(self._audit(body, epoch, False))
            return self._setpoints(steps[k], epoch, repeat=False)

    def _epoch(self, time, df: pd.DataFrame) -> pd.Timestamp | None:
        for cand in (self.start, time):
            if cand is not None and not isinstance(cand, (int, float)):
                _, clock = parse_time(cand, None)
                if clock is not None:
                    return clock
        clocks = df.loc[df["ok"] & df["clock"].notna(), "clock"]
        return max(clocks) if len(clocks) else None

    def _step_of(self, time, df: pd.DataFrame, epoch, steps: list) -> int:
        if time is None:
            ok = df.loc[df["ok"], "time_s"].dropna()
            if ok.empty:
                raise MeasurementError("no readable reading and no time given", field="time",
                                       fix="give --at TIME (or readings with times)")
            t = float(ok.max())
        else:
            t = _seconds(time, epoch)
        k = int(math.floor((t + TIME_TOL_S) / self.dt))
        if k < 0:
            raise MeasurementError(f"time {time} is before the state's start", field="time",
                                   fix="give a time after the first call's")
        if k >= self.n_steps:
            raise DwqcError(
                f"step {k} ({clock_hm(k * self.dt)}) is past the scenario's duration "
                f"({self.n_steps} control steps): its models end there", field="time",
                fix="lengthen time.duration (and identify again) or start a new --state")
        return k


_SI = ("LPS", "LPM", "MLD", "CMH", "CMD", "CMS")


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return len(a) == len(b) and all(x == y for x, y in zip(a, b))


def _seconds(time, epoch) -> float:
    if isinstance(time, (int, float, np.integer, np.floating)) and not isinstance(time, bool):
        return float(time)
    if isinstance(time, pd.Timestamp) or (isinstance(time, str) and ("-" in time or "T" in time)):
        _, clock = parse_time(time, None)
        if clock is None:
            raise MeasurementError(f"cannot read time {time!r}", field="time",
                                   fix="an ISO 8601 clock time or seconds since the start")
        if epoch is None:
            raise MeasurementError("a clock time, but this state counts seconds since its "
                                   "start", field="time", fix="give seconds since the start")
        return (clock - epoch).total_seconds()
    try:
        return parse_seconds(time)
    except ValueError as exc:
        raise MeasurementError(str(exc), field="time",
                               fix="an ISO 8601 clock time or seconds since the start") from None


def _clock(epoch, t: float) -> str | None:
    return None if epoch is None else (epoch + pd.Timedelta(seconds=float(t))).isoformat()
