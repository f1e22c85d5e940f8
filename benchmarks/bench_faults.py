"""Fault tolerance on generated scenarios: one 4 h pipe break on a critical pipe, mid-window.

    python benchmarks/bench_faults.py                                  # Net3, ky3, BWSN_Network_1
    python benchmarks/bench_faults.py --networks Net3 --json after.json
    python benchmarks/bench_faults.py --compare before.json after.json
    python benchmarks/bench_faults.py --detection --networks Net3 ky3 --work DIR --json det.json

Per network, in its own process: ``scenario new`` (the generated scenario, K boosters and M
monitored nodes as in bench_any_network), ``partition`` of it (the normal state's critical
pipes: a bridge whose loss leaves a booster or its whole zone without supply), then the break
of one critical pipe added as a fault (the one cutting off the fewest monitored nodes, ties by
fewest nodes; where none is critical, the pipe at a booster carrying the most water; ``--pipe
NET=LINK`` picks another) for 4 h, centred in the evaluation window with the 6 h after the
repair inside it (36 h generated, the window after the generator's warm-up: 24 h on these
networks, the break from 7 h into it).
Nothing else of the generated scenario is changed. Three closed loops on EPANET: rfmpc (the
generated controller with the fault; its fault detection as generated), the best constant
dosing the generator wrote (its boosters' initial values) and PI. Reported per controller: in
band overall, during the fault, in the 6 h after the repair, chlorine (kg); for rfmpc the
detection delays of the break and the repair (min, from ``operational_state_events``) and the
controller's steps on the fault-state models. ``--residual``: rfmpc with the residual
fault detector (measured flows against each state's predicted ones) instead.
``--clairvoyant``: a fourth closed loop, the clairvoyant yardstick (the best hourly schedule
for this very plant, break included, knowing its future: planning.clairvoyant), which says
how much of the break and the 6 h after it any schedule holds (it minimises the violation
over the whole window, so it bounds what is attainable there only roughly).

``--detection`` runs no closed loop: per network, the generated residual detector is replayed
on the plant's hydraulics (what it reads, flows and heads, no booster changes) with the break,
giving the break's and the repair's detection delays (and the break's first effect on the
plant: a pipe that carries no water at the break changes nothing until water would pass), and
on a fault-free 48 h run of the same scenario with the break still a candidate state, giving
every operational-state event (a false alarm: any switch away from normal). Seconds per
network after the generated scenario and its partition, which ``--work`` keeps.

``--compare`` prints the rfmpc rows of two saved runs side by side (before / after a change)
with the constant dosing's. Networks: ``/tmp/nets`` or the epyt wheel's (bench_any_network).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_any_network import SIZES, network_inp, size_of as _size_of  # noqa: E402

SIZES = {**SIZES, "ky3": (4, 10), "ky7": (4, 10)}
DEFAULT = ("Net3", "ky3", "BWSN_Network_1")
FAULT_H, AFTER_H = 4.0, 6.0
NETS = Path("/tmp/nets")


def _inp(name: str) -> Path:
    local = NETS / f"{name}.inp"
    if local.is_file():
        return local
    if name == "Net3" and (ROOT / "inp" / "Net3.inp").is_file():
        return ROOT / "inp" / "Net3.inp"
    got = network_inp(name)
    if got is None:
        raise SystemExit(f"{name}: no .inp (put it in {NETS})")
    return got


def pick_pipe(part: dict, monitored: list[str]) -> dict | None:
    """The normal state's critical pipe cutting off the fewest monitored nodes (then nodes)."""
    normal = next(s for s in part["states"] if not s["active_faults"])
    pipes = [p for p in normal.get("critical_pipes", []) if p.get("boosters")]
    mon = set(monitored)
    pipes.sort(key=lambda p: (len(mon & set(p["nodes_cut_off"])), len(p["nodes_cut_off"]),
                              str(p["link"])))
    return {**pipes[0], "kind": "critical"} if pipes else None


def main_of_top_booster(scen: Path) -> dict | None:
    """Where no pipe is critical: the pipe at a booster's node carrying the most water (mean
    absolute flow of the normal state's predicted hydraulics), among every booster's."""
    from dwqc_cli import pipeline
    loaded, net = pipeline.load_checked(scen)
    rec = pipeline.predicted_hydraulics(loaded, net)[frozenset()]
    q = np.abs(np.asarray(rec.flow, dtype=float)).mean(axis=0)
    ln = np.asarray(net.link_nodes)
    best = None
    for b in loaded.scenario.booster_ids:
        i = net.node_index(b)
        for j in np.nonzero((ln[:, 0] == i) | (ln[:, 1] == i))[0]:
            if net.link_types[j] == "pipe" and (best is None or q[j] > best[0]):
                best = (q[j], net.link_ids[j], b)
    return (None if best is None else
            {"link": best[1], "boosters": [best[2]], "nodes_cut_off": [], "kind": "main"})


def _hhmm(s: float) -> str:
    m = int(round(s / 60.0))
    return f"{m // 60}:{m % 60:02d}"


def _shares(record, t0: float, t1: float) -> float | None:
    """In-band share of the monitored node-steps with t0 <= t < t1 (true chlorine)."""
    from dwqc_cli.config.bands import band_arrays, in_band
    t = record.times
    sel = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    if not sel.any():
        return None
    lo, hi = band_arrays(record.scenario)
    return float(in_band(record.chlorine[sel], lo, hi).mean())


def _with(path: Path, out: Path, **changes) -> Path:
    import yaml
    data = yaml.safe_load(path.read_text())
    data.update(changes)
    data["name"] = out.stem
    data["network"] = str((path.parent / data["network"]).resolve())
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def the_break(scen: Path, sc, part: dict, monitored: list[str], pipe: str | None):
    """The break a network's run gets: (the pipe picked, as :func:`pick_pipe` records it, its
    start and end in s, the fault as the scenario writes it), or None where no pipe qualifies.
    ``pipe`` names one instead; the 4 h break is centred in the evaluation window so that the
    6 h after the repair stay inside it."""
    from dwqc_cli.config.checks import evaluation_window
    crit = ({"link": pipe, "boosters": [], "nodes_cut_off": [], "kind": "given"} if pipe
            else pick_pipe(part, monitored) or main_of_top_booster(scen))
    if crit is None:
        return None
    start, end = evaluation_window(sc, float(sc.time.duration))
    f0 = start + max(0.0, (end - start) / 3600.0 - FAULT_H - AFTER_H) / 2.0 * 3600.0
    f0 = round(f0 / 300.0) * 300.0
    f1 = f0 + FAULT_H * 3600.0
    fault = {"id": "break", "type": "pipe_break", "link": str(crit["link"]),
             "start": _hhmm(f0), "end": _hhmm(f1)}
    return crit, f0, f1, fault


def chain(name: str, k: int, m: int, hours: float, work: Path, pipe: str | None,
          residual: bool = False, booster_type: str = "SETPOINT",
          clairvoyant: bool = False) -> dict:
    """Generate, break, run the three controllers on one network: a JSON-able row."""
    from dwqc_cli import api
    from dwqc_cli.config import load_scenario
    from dwqc_cli.config.checks import evaluation_window

    row: dict = {"network": name, "K/M": f"{k}/{m}", "booster_type": booster_type}
    scen = work / f"{name}.yaml"
    t0 = time.perf_counter()
    gen = api.scenario_new(_inp(name), k, m, scen, controller="rfmpc", mode=None,
                           duration_h=hours, overwrite=True, booster_type=booster_type)
    row["mode"] = gen.scenario.controller.mode
    part = api.partition(scen).to_json()
    row["new_partition_s"] = time.perf_counter() - t0
    sc = gen.scenario
    got = the_break(scen, sc, part, list(gen.monitored), pipe)
    if got is None:
        row["error"] = "no critical pipe and no pipe at a booster"
        return row
    crit, f0, f1, fault = got
    start, end = evaluation_window(sc, float(sc.time.duration))
    row.update(pipe=str(crit["link"]), pipe_kind=crit["kind"], pipe_boosters=crit["boosters"],
               pipe_cuts_off=len(crit["nodes_cut_off"]), fault_h=[f0 / 3600, f1 / 3600],
               window_h=[start / 3600, end / 3600])
    extra = {}
    if residual:          # the residual detector instead of the generated detection
        import yaml
        c = yaml.safe_load(scen.read_text())["controller"]
        extra["controller"] = {**c, "fault_detection": {"mode": "residual"}}
    broken = _with(scen, work / f"{name}_break.yaml", faults=[fault], **extra)
    runs = {"rfmpc": broken,
            "constant": _with(broken, work / f"{name}_constant.yaml",
                              controller={"type": "constant", "values": gen.constant_values}),
            "pi": _with(broken, work / f"{name}_pi.yaml", controller={"type": "pi"})}
    if clairvoyant:
        runs["clairvoyant"] = _with(broken, work / f"{name}_clairvoyant.yaml",
                                    controller={"type": "clairvoyant"})
    row["fault_detection"] = load_scenario(broken).scenario.controller.fault_detection.mode
    for label, path in runs.items():
        t0 = time.perf_counter()
        res = api.simulate(path, work / f"run_{label}", report=False)
        kp = res.kpis
        row[label] = {"in_band": kp["in_band_fraction_overall"],
                      "fault": _shares(res.record, f0, f1),
                      "after": _shares(res.record, f1, f1 + AFTER_H * 3600.0),
                      "kg": kp["chlorine_injected_kg"], "s": time.perf_counter() - t0}
        if label == "rfmpc":
            ev = kp.get("operational_state_events") or []
            on = [e["time_s"] for e in ev if e.get("faults")]
            off = [e["time_s"] for e in ev if not e.get("faults") and e["time_s"] > f0]
            row[label]["detect_min"] = (on[0] - f0) / 60.0 if on else None
            row[label]["repair_detect_min"] = (off[0] - f1) / 60.0 if off else None
            fs = (kp.get("solver") or {}).get("fault_states") or {}
            row[label]["fault_state_steps"] = fs.get("steps")
    return row


def run_child(spec: str, hours: float, timeout: float, pipe: str | None, work: str | None,
              residual: bool = False, booster_type: str = "SETPOINT",
              clairvoyant: bool = False) -> dict:
    """:func:`chain` in a child process (row with its wall time); ``spec`` as
    :func:`size_of`."""
    name, k, m = size_of(spec)
    with tempfile.TemporaryDirectory(prefix=f"dwqc_faults_{name}_") as tmp:
        wdir = Path(work) / spec.replace(":", "_") if work else Path(tmp)
        wdir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, __file__, "--child", spec, "--hours", str(hours),
               "--work", str(wdir)] + (["--pipe", f"{name}={pipe}"] if pipe else []) + (
                   ["--residual"] if residual else []) + ["--booster-type", booster_type] + (
                   ["--clairvoyant"] if clairvoyant else [])
        t0 = time.perf_counter()
        try:
            p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
            out, err = p.stdout, p.stderr
        except subprocess.TimeoutExpired:
            out, err = "", "timeout"
    rows = [ln for ln in out.splitlines() if ln.startswith("{")]
    row = json.loads(rows[-1]) if rows else {"network": name, "error": (
        err.strip().splitlines() or ["?"])[-1]}
    row["wall_s"] = time.perf_counter() - t0
    return row


def size_of(spec: str) -> tuple[str, int, int]:
    """``NAME`` (a network of :data:`SIZES`, at its size) or ``NAME:K:M`` (any network of
    ``/tmp/nets`` or the epyt wheel, K boosters and M monitored nodes)."""
    return _size_of(spec, SIZES)


def _f(v, fmt=".3f") -> str:
    return "-" if v is None else format(v, fmt)


def table(rows: list[dict]) -> None:
    print("| network | K/M, mode | pipe (cuts off) | controller | in band | fault | 6 h after | kg "
          "| detection / repair (min) |")
    print("|---|---|---|---|---:|---:|---:|---:|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['network']} | error: {r['error']} |")
            continue
        for c in ("rfmpc", "constant", "pi", "clairvoyant"):
            if c not in r:
                continue
            x = r[c]
            det = (f"{_f(x.get('detect_min'), '.0f')} / {_f(x.get('repair_detect_min'), '.0f')}"
                   if c == "rfmpc" else "")
            print(f"| {r['network']} | {r['K/M']} {r['mode']} | {r['pipe']} ({r['pipe_cuts_off']})"
                  f" | {c} | {_f(x['in_band'])} | {_f(x['fault'])} | {_f(x['after'])} | "
                  f"{x['kg']:.3f} | {det} |")


def compare(a: list[dict], b: list[dict]) -> None:
    print("| network | pipe | rfmpc before: in band / fault / after | after | constant: in band "
          "/ fault / after | kg before / after |")
    print("|---|---|---|---|---|---|")
    bb = {r["network"]: r for r in b}
    for r in a:
        s = bb.get(r["network"])
        if s is None or "error" in r or "error" in s:
            print(f"| {r['network']} | error |")
            continue
        x, y, c = r["rfmpc"], s["rfmpc"], s["constant"]
        trip = lambda d: f"{_f(d['in_band'])} / {_f(d['fault'])} / {_f(d['after'])}"  # noqa
        print(f"| {r['network']} | {r['pipe']} | {trip(x)} | {trip(y)} | {trip(c)} | "
              f"{x['kg']:.3f} / {y['kg']:.3f} |")


# --------------------------------------------------------------------------- detection alone

def _loaded_for(broken: Path, hours: float | None):
    """The scenario at ``broken``, its duration replaced by ``hours`` (a copy beside it)."""
    import yaml
    from dwqc_cli.config import load_scenario
    if hours is None:
        return load_scenario(broken)
    data = yaml.safe_load(broken.read_text())
    data["time"]["duration"] = f"{hours:g}h"
    path = broken.with_name(f"{broken.stem}_{hours:g}h.yaml")
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return load_scenario(path)


def _replay(broken: Path, faults: list, hours: float | None = None) -> dict:
    """The scenario's residual detector against its plant's hydraulics, no controller.

    The detector reads link flows and node heads, which no booster's chlorine changes, so
    EPANET's hydraulics with ``faults`` switched at their times are what the closed loop's
    plant measures at each control step (``tests/test_detection.py`` checks it). The
    candidate states are the scenario's (its faults held from t = 0); ``hours`` replaces the
    duration. Returns {events: [(time_s, [fault ids])], plant: HydraulicRecord, normal, dt,
    max_residual, cpu_s}."""
    from dwqc_cli import pipeline
    from dwqc_cli.control.supervisor import residual_detector
    from dwqc_cli.plant import simulate_hydraulics

    c0 = time.process_time()
    loaded = _loaded_for(broken, hours)
    sc, net = loaded.scenario, pipeline.network_of(loaded)
    pred = pipeline.predicted_hydraulics(loaded, net)
    dt, dur = float(sc.time.control_step), float(sc.time.duration)
    plant = simulate_hydraulics(net.path, faults, duration_s=dur, control_step_s=dt,
                                scenario=sc, network=net)
    det = residual_detector(sc, net, pred)
    events, known = [], frozenset()
    for k in range(int(round(dur / dt))):
        t = k * dt
        i = plant.at(t)
        got = det.update(t, SimpleNamespace(flow=plant.flow[i], head=plant.head[i]))
        if got != known:
            events.append((t, sorted(got)))
            known = got
    return {"events": events, "plant": plant, "normal": pred[frozenset()], "dt": dt,
            "max_residual": max((r for _, r in det.residuals), default=0.0),
            "cpu_s": time.process_time() - c0}


class _Watch:
    """A controller wrapper feeding every measurement to a detector first (as the DSSRFMPC's
    supervisor reads them) and keeping the detector's changes of state."""

    def __init__(self, inner, detector):
        self.inner, self.detector, self.events = inner, detector, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def make_step(self, time_s, measurements):
        got = sorted(self.detector.update(time_s, measurements))
        if got != (self.events[-1][1] if self.events else []):
            self.events.append((time_s, got))
        return self.inner.make_step(time_s, measurements)


def _noisy_free(broken: Path, hours: float, demand: float, seed: int) -> dict:
    """A fault-free closed loop of ``hours`` on a plant whose junction demands are off by up
    to +-``demand`` (redrawn hourly), the best constant dosing in the loop, with the
    scenario's residual detector (the break still a candidate state) watching it: its events
    and largest normal residual."""
    from dwqc_cli import pipeline
    from dwqc_cli.config.models import ConstantSettings, Uncertainty
    from dwqc_cli.control import build_controller
    from dwqc_cli.control.supervisor import residual_detector
    from dwqc_cli.simulate import run_closed_loop

    c0 = time.process_time()
    loaded = _loaded_for(broken, hours)
    sc, net = loaded.scenario, pipeline.network_of(loaded)
    det = residual_detector(sc, net, pipeline.predicted_hydraulics(loaded, net))
    free = sc.model_copy(update={"faults": [], "controller": ConstantSettings(),
                                 "uncertainty": Uncertainty(demand=demand, seed=seed)})
    watch = _Watch(build_controller(free, net), det)
    run_closed_loop(free, net, watch)
    return {"events": watch.events, "cpu_s": time.process_time() - c0,
            "max_residual": max((r for _, r in det.residuals), default=0.0)}


def _first_effect(plant, normal, t0: float, t1: float, dt: float) -> float | None:
    """First control step in [t0, t1) at which the faulted plant's flows or heads differ from
    the fault-free plant's at all (0.1 % of a link's mean flow, floored at 1 % of the median
    link's; 1 mm of head): a break of a pipe that carries no water changes nothing until the
    network would send water through it, and no detector can see it earlier."""
    mean = np.abs(normal.flow).mean(axis=0)
    scale = np.maximum(mean, 0.01 * float(np.median(mean)))
    t = t0
    while t < t1:
        i, j = plant.at(t), normal.at(t)
        dq = np.abs(plant.flow[i] - normal.flow[j]) / scale
        dh = np.abs(plant.head[i] - normal.head[j])
        if np.nanmax(dq) > 1e-3 or np.nanmax(dh) > 1e-3:
            return t
        t += dt
    return None


def detection(name: str, k: int, m: int, work: Path, pipe: str | None, hours: float,
              fault_free_h: float = 48.0, demand: float = 0.1, seed: int = 1) -> dict:
    """Residual detection on one network's generated scenario, without a controller: the
    break's and the repair's detection delays (from the fault's start and end, and from the
    break's first effect on the plant), and every operational-state event of a fault-free
    ``fault_free_h`` run of the same scenario with the break still a candidate state (a false
    alarm: any switch away from normal) — on the plant the predictions describe, and on one
    whose demands are off by +-``demand`` (0: not run). The generated scenario is reused from
    ``work``."""
    from dwqc_cli import api
    from dwqc_cli.config import load_scenario

    row: dict = {"network": name, "K/M": f"{k}/{m}"}
    scen = work / f"{name}.yaml"
    if not scen.is_file():
        api.scenario_new(_inp(name), k, m, scen, controller="rfmpc", mode=None,
                         duration_h=hours, overwrite=True)
    sc = load_scenario(scen).scenario
    part = api.partition(scen).to_json()
    got = the_break(scen, sc, part, list(sc.monitored_ids), pipe)
    if got is None:
        row["error"] = "no critical pipe and no pipe at a booster"
        return row
    crit, f0, f1, fault = got
    row.update(pipe=str(crit["link"]), pipe_kind=crit["kind"], fault_h=[f0 / 3600, f1 / 3600],
               fault_detection=sc.controller.fault_detection.mode
               if hasattr(sc.controller, "fault_detection") else None)
    broken = _with(scen, work / f"{name}_break.yaml", faults=[fault])
    faults = list(load_scenario(broken).scenario.faults)
    run = _replay(broken, faults)
    dt = run["dt"]
    on = [t for t, f in run["events"] if f and t >= f0]
    off = [t for t, f in run["events"] if not f and t >= f1]
    eff = _first_effect(run["plant"], run["normal"], f0, f1, dt)
    row.update(dt_min=dt / 60.0, effect_min=None if eff is None else (eff - f0) / 60.0,
               detect_min=(on[0] - f0) / 60.0 if on else None,
               repair_detect_min=(off[0] - f1) / 60.0 if off else None,
               events=[[t / 3600.0, f] for t, f in run["events"]], replay_cpu_s=run["cpu_s"])
    free = _replay(broken, [], hours=fault_free_h)
    row.update(false_alarm_h=fault_free_h,
               false_alarms=[[t / 3600.0, f] for t, f in free["events"]],
               false_alarm_max_residual=free["max_residual"], fault_free_cpu_s=free["cpu_s"])
    if demand > 0:
        noisy = _noisy_free(broken, fault_free_h, demand, seed)
        row.update(noisy_demand=demand, noisy_seed=seed,
                   noisy_false_alarms=[[t / 3600.0, f] for t, f in noisy["events"]],
                   noisy_max_residual=noisy["max_residual"], noisy_cpu_s=noisy["cpu_s"])
    return row


def detection_table(rows: list[dict]) -> None:
    """Markdown table of :func:`detection` rows."""
    def steps(v, dt):
        return "never" if v is None else f"{v:.0f} ({v / dt:.0f})"
    print("| network | pipe | break (h) | first effect (min) | detection: break, min (steps) "
          "| repair, min (steps) | false alarms, fault-free run | ... demand +-x |")
    print("|---|---|---|---:|---:|---:|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['network']} | error: {r['error']} |")
            continue
        dt = r["dt_min"]
        fa = len([e for e in r["false_alarms"] if e[1]])
        noisy = ("-" if "noisy_false_alarms" not in r else
                 f"{len([e for e in r['noisy_false_alarms'] if e[1]])} at +-{r['noisy_demand']:g}"
                 f" (max residual {r['noisy_max_residual']:.2f})")
        print(f"| {r['network']} | {r['pipe']} ({r['pipe_kind']}) | {r['fault_h'][0]:g}-"
              f"{r['fault_h'][1]:g} | {_f(r['effect_min'], '.0f')} | "
              f"{steps(r['detect_min'], dt)} | {steps(r['repair_detect_min'], dt)} | "
              f"{fa} in {r['false_alarm_h']:g} h (max residual "
              f"{r['false_alarm_max_residual']:.3f}) | {noisy} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--networks", nargs="*", default=list(DEFAULT), metavar="NAME[:K:M]",
                    help=f"networks ({', '.join(SIZES)} at their sizes, or any other network "
                    "of /tmp/nets or the epyt wheel as NAME:K:M)")
    ap.add_argument("--hours", type=float, default=36.0, help="generated duration (its "
                    "evaluation window starts after the warm-up the generator measures)")
    ap.add_argument("--timeout", type=float, default=3600.0)
    ap.add_argument("--pipe", action="append", default=[], help="NET=LINK: break this pipe")
    ap.add_argument("--work", help="keep each network's files here (identification cached)")
    ap.add_argument("--residual", action="store_true",
                    help="rfmpc with residual fault detection instead of the generated one")
    ap.add_argument("--detection", action="store_true",
                    help="no closed loop: the generated residual detector against the plant's "
                    "hydraulics (break and repair detection delays) and a fault-free 48 h run "
                    "of the same scenario with the break a candidate (false alarms)")
    ap.add_argument("--demand", type=float, default=0.1, help="--detection: the fault-free "
                    "48 h run again on a plant with demands off by +-this (0: skip)")
    ap.add_argument("--booster-type", default="SETPOINT", choices=["SETPOINT", "FLOWPACED"],
                    help="the generated boosters' type (FLOWPACED: dosing pumps)")
    ap.add_argument("--clairvoyant", action="store_true",
                    help="also the clairvoyant yardstick under the break (what any schedule "
                    "holds)")
    ap.add_argument("--child")
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    a = ap.parse_args()
    pipes = dict(p.split("=", 1) for p in a.pipe)
    if a.compare:
        compare(*(json.loads(p.read_text()) for p in a.compare))
        return
    if a.detection:
        rows = []
        for spec in a.networks:
            name, k, m = size_of(spec)
            wdir = Path(a.work or tempfile.mkdtemp(prefix="dwqc_detect_")) / name
            wdir.mkdir(parents=True, exist_ok=True)
            try:
                row = detection(name, k, m, wdir, pipes.get(name), a.hours, demand=a.demand)
            except Exception as exc:  # noqa: BLE001  (one network's failure is its row)
                row = {"network": name, "error": f"{type(exc).__name__}: {exc}"}
            rows.append(row)
            print(json.dumps(row, default=float), flush=True)
            if a.json:
                a.json.write_text(json.dumps(rows, indent=2, default=float))
        detection_table(rows)
        return
    if a.child:
        name, k, m = size_of(a.child)
        print(json.dumps(chain(name, k, m, a.hours, Path(a.work), pipes.get(name),
                               a.residual, a.booster_type, a.clairvoyant), default=float))
        return
    rows = []
    for spec in a.networks:
        row = run_child(spec, a.hours, a.timeout, pipes.get(size_of(spec)[0]), a.work,
                        a.residual, a.booster_type, a.clairvoyant)
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
        if a.json:
            a.json.write_text(json.dumps(rows, indent=2, default=float))
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    table(rows)


if __name__ == "__main__":
    main()
