"""What a report needs from a run directory, loaded once into plain arrays.

Times are in hours (``t_h``), chlorine and bands in mg/L, booster values in mg/L (MASS boosters
mg/min). Files read: ``timeseries.parquet``, ``kpis.json``, ``scenario.resolved.yaml`` (all
required), ``manifest.json``, ``states.parquet``, ``partition.json``/``zones.json`` (optional).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from dwqc_cli.errors import DwqcError
from dwqc_cli.io.safefile import read_capped, walk_plain
from dwqc_cli.results.kpis import compute_kpis, safety_zone_range
from dwqc_cli.results.tables import BASELINE, read_parquet_metadata

REQUIRED = ("timeseries.parquet", "kpis.json", "scenario.resolved.yaml")
STATES_COLUMNS = ("time_s", "zone", "state", "omega")
REPORT_VARIABLES = ("chlorine_mg_L", "chlorine_measured_mg_L", "injection_mg_L")
PLANT_FAULT_LINK_TYPES = ("pipe_break", "pipe_leak", "valve_fault", "pump_failure")


class ReportError(DwqcError):
    """A run directory cannot be reported (missing or unreadable files)."""


@dataclass(frozen=True)
class Series:
    """Values over time: ``t_h`` (hours, shape (T,)) and ``values`` (T, len(ids))."""

    t_h: np.ndarray
    ids: tuple[str, ...]
    values: np.ndarray

    def column(self, element: str) -> np.ndarray:
        return self.values[:, self.ids.index(element)]


@dataclass(frozen=True)
class FaultWindow:
    """A fault from the scenario: ``start_h``..``end_h`` (None = until the end)."""

    id: str
    type: str
    start_h: float
    end_h: float | None
    link: str | None = None
    node: str | None = None


@dataclass(frozen=True)
class Baseline:
    """The uncontrolled run: chlorine at the monitored nodes and its in-band shares (0..1)."""

    chlorine: Series
    in_band_fraction: dict[str, float]
    in_band_fraction_overall: float | None
    tightened_band_fraction_overall: float | None = None


@dataclass
class RunData:
    """One run directory, ready to plot and tabulate."""

    path: Path
    label: str
    scenario: dict[str, Any]
    kpis: dict[str, Any]
    manifest: dict[str, Any] | None
    chlorine: Series  # true chlorine at monitored nodes
    measured: Series | None
    injection: Series
    band: dict[str, tuple[float, float]]
    safety_zone: float
    faults: list[FaultWindow]
    states: pd.DataFrame | None
    zones: dict[str, list[str]] | None
    network: Any = None  # dwqc_cli.plant.Network, or None when the .inp is not readable
    notes: list[str] = field(default_factory=list)
    cooperation: pd.DataFrame | None = None  # DSSRFMPC per step (cooperation.parquet)
    baseline: "Baseline | None" = None        # the uncontrolled run (baseline.parquet)
    critical_pipes: list[dict[str, Any]] = field(default_factory=list)  # normal state
    display_dir: Path | None = None           # the final run directory (not the staging one)

    @property
    def monitored(self) -> tuple[str, ...]:
        return self.chlorine.ids

    @property
    def boosters(self) -> tuple[str, ...]:
        return self.injection.ids

    @property
    def duration_h(self) -> float:
        return float(self.chlorine.t_h[-1]) if self.chlorine.t_h.size else 0.0

    @property
    def bounds(self) -> dict[str, tuple[float, float, str]]:
        """Booster -> (u_min, u_max, source type) from the resolved scenario."""
        out = {}
        for b in self.scenario.get("boosters") or []:
            out[str(b["node"])] = (float(b.get("u_min", 0.0)), float(b.get("u_max", 1.0)),
                                   str(b.get("type", "SETPOINT")))
        return out

    @property
    def zoneless_boosters(self) -> list[str]:
        """Boosters in no zone: they control no monitored node (known only with zones)."""
        if not self.zones:
            return []
        members = {x for nodes in self.zones.values() for x in nodes}
        keyed = {z for z, nodes in self.zones.items() if nodes}
        return [b for b in self.boosters if b not in members and b not in keyed]

    @property
    def faulted_links(self) -> list[FaultWindow]:
        return [f for f in self.faults if f.link and f.type in PLANT_FAULT_LINK_TYPES]


def _series(df: pd.DataFrame, variable: str, order: list[str] | None = None) -> Series | None:
    sub = df[df["variable"] == variable]
    if sub.empty:
        return None
    wide = sub.pivot_table(index="time_s", columns="element", values="value", aggfunc="first",
                           observed=True, dropna=False)
    cols = [str(c) for c in wide.columns]
    wide.columns = cols
    if order:
        cols = [c for c in order if c in wide.columns] + [c for c in cols if c not in order]
    wide = wide[cols]
    return Series(t_h=wide.index.to_numpy(dtype=float) / 3600.0, ids=tuple(cols),
                  values=wide.to_numpy(dtype=float))


MAX_JSON_BYTES = 256 << 20
"""Largest kpis.json / manifest.json / zones file of a run directory read (a link, FIFO or
device is never opened: :func:`dwqc_cli.io.safefile.read_capped`)."""


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(read_capped(path, MAX_JSON_BYTES).decode("utf-8"))
    except (OSError, ValueError) as exc:
        raise ReportError(f"cannot read: {exc}", file=str(path),
                          fix="re-run the scenario to rewrite its run directory") from None


def _zones(run_dir: Path) -> dict[str, list[str]] | None:
    """Zone -> node ids from ``partition.json`` or ``zones.json`` in the run directory.

    Accepted shapes: ``dwqc partition --out``'s partition.json (the normal state's zones, one per
    booster), {"zones": {zone: [nodes]}}, {"zones": [{"name"|"id"|"booster": z, "nodes": [...]}]},
    {"node_zone": {node: zone}}, or {zone: [nodes]}."""
    for name in ("partition.json", "zones.json"):
        p = run_dir / name
        if not p.is_file():
            continue
        try:
            data = json.loads(read_capped(p, MAX_JSON_BYTES).decode("utf-8"))
        except (OSError, ValueError):
            return None
        return _zones_from(data)
    return None


def _zones_from(data: Any) -> dict[str, list[str]] | None:
    if not isinstance(data, dict):
        return None
    if isinstance(data.get("states"), list) and data["states"]:  # dwqc partition --out
        normal = data["states"][0]
        return _zones_from({"zones": normal.get("zones")}) if isinstance(normal, dict) else None
    if isinstance(data.get("node_zone"), dict):
        out: dict[str, list[str]] = {}
        for node, z in data["node_zone"].items():
            out.setdefault(str(z), []).append(str(node))
        return out
    zones = data.get("zones", data)
    if isinstance(zones, list):
        out = {}
        for k, z in enumerate(zones):
            if isinstance(z, dict) and isinstance(z.get("nodes"), list):
                zid = z.get("name", z.get("id", z.get("booster", k)))
                out[str(zid)] = [str(n) for n in z["nodes"]]
        return out or None
    if isinstance(zones, dict):
        out = {}
        for z, v in zones.items():
            nodes = v.get("nodes") if isinstance(v, dict) else v
            if isinstance(nodes, list):
                out[str(z)] = [str(n) for n in nodes]
        return out or None
    return None


def _faults(scenario: dict[str, Any], duration_h: float) -> list[FaultWindow]:
    out = []
    for f in scenario.get("faults") or []:
        try:
            start = float(f["start"]) / 3600.0
        except (KeyError, TypeError, ValueError):
            continue
        end = f.get("end")
        out.append(FaultWindow(id=str(f.get("id")), type=str(f.get("type")), start_h=start,
                               end_h=float(end) / 3600.0 if end is not None else None,
                               link=None if f.get("link") is None else str(f["link"]),
                               node=None if f.get("node") is None else str(f["node"])))
    return out


def _states(run_dir: Path) -> pd.DataFrame | None:
    p = run_dir / "states.parquet"
    if not p.is_file():
        return None
    try:
        df = pd.read_parquet(p)
    except Exception as exc:  # noqa: BLE001 - any parquet failure is the same user problem
        raise ReportError(f"cannot read: {exc}", file=str(p),
                          fix="re-run the scenario to rewrite states.parquet") from None
    missing = [c for c in STATES_COLUMNS if c not in df.columns]
    if missing:
        raise ReportError(f"missing column(s) {', '.join(missing)}", file=str(p),
                          fix="states.parquet needs time_s, zone, state, omega")
    df = df.copy()
    df["zone"] = df["zone"].astype(str)
    df["state"] = df["state"].astype(str)
    return df.sort_values(["zone", "time_s"]).reset_index(drop=True)


def _cooperation(run_dir: Path) -> pd.DataFrame | None:
    """cooperation.parquet (time_s, iterations, and with the centralised comparison cost,
    cost_centralized), or None; an unreadable file is a note-free omission (optional plot)."""
    p = run_dir / "cooperation.parquet"
    if not p.is_file():
        return None
    try:
        df = pd.read_parquet(p)
    except Exception:  # noqa: BLE001
        return None
    if (not {"time_s", "iterations"} <= set(df.columns) or df.empty
            or not np.isfinite(df["iterations"].to_numpy(float)).any()):
        return None
    return df.sort_values("time_s").reset_index(drop=True)


def _read_timeseries(run_dir: Path) -> pd.DataFrame:
    """Only the report's variables (chlorine, bands, injections): a large network's flows and
    pressures are most of the file and are never loaded."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(run_dir / "timeseries.parquet",
                              columns=["time_s", "element", "variable", "value"])
        var = pc.cast(table["variable"], "string")
        table = table.filter(pc.is_in(var, value_set=pa_array(REPORT_VARIABLES)))
    except Exception as exc:  # noqa: BLE001 - any parquet failure is the same user problem
        raise ReportError(f"cannot read timeseries.parquet: {exc}", file=str(run_dir),
                          fix="re-run the scenario") from None
    df = table.to_pandas()
    for c in ("element", "variable"):
        df[c] = df[c].astype(str)
    return df


def pa_array(values):
    import pyarrow as pa

    return pa.array(list(values), type=pa.string())


def _baseline(run_dir: Path, given: Any, order: tuple[str, ...]) -> Baseline | None:
    """``given`` (a RunRecord of the uncontrolled run, or a Baseline), else
    ``baseline.parquet`` in the run directory, else None."""
    if isinstance(given, Baseline):
        return given
    if given is not None:
        k = compute_kpis(given)
        ids = tuple(given.scenario.monitored_ids)
        return Baseline(Series(np.asarray(given.times, float) / 3600.0, ids,
                               np.asarray(given.chlorine, float)),
                        k.get("in_band_fraction") or {}, k.get("in_band_fraction_overall"),
                        k.get("tightened_band_fraction_overall"))
    p = run_dir / BASELINE
    if not p.is_file():
        return None
    try:
        df = pd.read_parquet(p)
        meta = read_parquet_metadata(p)
    except Exception as exc:  # noqa: BLE001 - any parquet failure is the same user problem
        raise ReportError(f"cannot read: {exc}", file=str(p),
                          fix="re-run the scenario to rewrite baseline.parquet") from None
    ids = tuple(n for n in order if n in df.columns) or tuple(c for c in df.columns
                                                              if c != "time_s")
    return Baseline(Series(df["time_s"].to_numpy(float) / 3600.0, ids,
                           df[list(ids)].to_numpy(float)),
                    {str(k): float(v) for k, v in (meta.get("in_band_fraction") or {}).items()},
                    meta.get("in_band_fraction_overall"),
                    meta.get("tightened_band_fraction_overall"))


def partition_facts(scenario: dict[str, Any], network: Any) -> tuple[dict[str, list[str]], list[dict]]:
    """Zones (booster -> monitored nodes it controls) and critical pipes of the normal state,
    from the partition of the resolved scenario (one hydraulic run; 0.35 s on the benchmark)."""
    from dwqc_cli.config.checks import resolved_duration
    from dwqc_cli.config.models import Scenario
    from dwqc_cli.hydraulics.states import state_hydraulics
    from dwqc_cli.partition import partition

    sc = Scenario.model_validate({k: v for k, v in scenario.items() if k != "extends"})
    # the normal state alone (operational_states' first), not every fault state's hydraulics
    normal = [state_hydraulics(network, [], duration_s=float(resolved_duration(sc, network)),
                               control_step_s=float(sc.time.control_step), scenario=sc,
                               name="normal")]
    return _facts_of(partition(sc, network, states=normal), sc.booster_ids)


def cached_partition_facts(loaded: Any, network: Any) -> tuple[dict, list] | None:
    """:func:`partition_facts` from the partition cache entry of ``loaded`` (a
    LoadedScenario) when it has one, which every run of a partitioning controller leaves
    (its normal state is the same partition: states are partitioned one by one); None
    otherwise. ``dwqc simulate`` passes these to the report instead of partitioning again."""
    from dwqc_cli.io.cache import open_entry
    from dwqc_cli.partition.cache import cached_partition, entry_dir

    d = entry_dir(loaded, network)
    if open_entry(d, d.name) is None:
        return None
    return _facts_of(cached_partition(loaded, network), loaded.scenario.booster_ids)


def _facts_of(result: Any, booster_ids) -> tuple[dict[str, list[str]], list[dict]]:
    state = result.to_json()["states"][0]
    zones = _zones_from({"zones": state.get("zones")}) or {}
    for b in state.get("boosters") or booster_ids:     # boosters that control nothing
        zones.setdefault(str(b), [])
    return zones, list(state.get("critical_pipes") or [])


def _run_series(run_dir: Path, scenario: dict[str, Any], record: Any
                ) -> tuple[Series, Series | None, Series]:
    """(chlorine at the monitored nodes, as measured, booster values) from ``record`` when
    given, else from timeseries.parquet."""
    if record is not None:
        t_h = np.asarray(record.times, dtype=float) / 3600.0
        sc = record.scenario
        mon, boo = tuple(sc.monitored_ids), tuple(sc.booster_ids)
        return (Series(t_h, mon, np.asarray(record.chlorine, dtype=float)),
                Series(t_h, mon, np.asarray(record.chlorine_measured, dtype=float)),
                Series(t_h, boo, np.asarray(record.injection, dtype=float)))
    mon = [str(m["node"]) for m in scenario.get("monitored") or []]
    boo = [str(b["node"]) for b in scenario.get("boosters") or []]
    df = _read_timeseries(run_dir)
    chl_all = _series(df, "chlorine_mg_L", mon)
    if chl_all is None:
        raise ReportError("timeseries.parquet has no chlorine_mg_L rows", file=str(run_dir),
                          fix="re-run the scenario")
    keep = ([i for i, e in enumerate(chl_all.ids) if e in mon] if mon
            else list(range(len(chl_all.ids))))
    chlorine = Series(chl_all.t_h, tuple(chl_all.ids[i] for i in keep), chl_all.values[:, keep])
    measured = _series(df, "chlorine_measured_mg_L", list(chlorine.ids))
    injection = (_series(df, "injection_mg_L", boo)
                 or Series(chlorine.t_h, (), np.zeros((len(chlorine.t_h), 0))))
    return chlorine, measured, injection


def load_run(run_dir: str | Path, *, kpis: dict | None = None, network: Any = None,
             label: str | None = None, record: Any = None, baseline: Any = None,
             display_dir: Path | None = None, facts: tuple | None = None) -> RunData:
    """Read a run directory (or a staging directory that has the three required files).

    ``record`` (a RunRecord of this run) supplies the time series directly instead of
    timeseries.parquet (used while ``dwqc simulate`` writes the run); ``baseline`` (the
    uncontrolled run's RunRecord) instead of baseline.parquet; ``display_dir`` is the directory
    the report names (the final one while a run is staged); ``facts`` the (zones, critical
    pipes) of :func:`partition_facts` when the caller has them."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportError("not a directory", file=str(run_dir),
                          fix="pass a run directory written by 'dwqc simulate'")
    missing = [f for f in REQUIRED if not (run_dir / f).is_file()]
    if missing:
        raise ReportError(f"not a dwqc run directory (missing {', '.join(missing)})",
                          file=str(run_dir), fix="pass a run directory written by 'dwqc simulate'")
    _, odd = walk_plain(run_dir)        # dwqc writes regular files only: never open the rest
    if odd:
        raise ReportError(f"{odd[0]} is a link, FIFO or device, not a file dwqc wrote",
                          file=str(run_dir), fix="re-run the scenario to rewrite its run directory")
    try:
        # libyaml's loader where installed: the pure-Python one took ~60 ms of the report
        scenario = yaml.load(read_capped(run_dir / "scenario.resolved.yaml", MAX_JSON_BYTES)
                             .decode("utf-8"), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise ReportError(f"cannot read scenario.resolved.yaml: {exc}", file=str(run_dir),
                          fix="re-run the scenario") from None
    kpis = kpis if kpis is not None else _read_json(run_dir / "kpis.json")
    manifest = _read_json(run_dir / "manifest.json") if (run_dir / "manifest.json").is_file() else None
    boo = [str(b["node"]) for b in scenario.get("boosters") or []]
    chlorine, measured, injection = _run_series(run_dir, scenario, record)
    band: dict[str, tuple[float, float]] = {}
    for n, (lo, hi) in (kpis.get("band_mg_L") or {}).items():
        band[str(n)] = (float(lo), float(hi))
    default = scenario.get("band") or {"low": 0.25, "high": 0.35}
    for n in chlorine.ids:
        band.setdefault(n, (float(default["low"]), float(default["high"])))
    sz = kpis.get("safety_zone_mg_L")
    notes: list[str] = []
    if network is None:
        try:
            from dwqc_cli.plant import read_network
            network = read_network(scenario["network"])
        except Exception as exc:  # noqa: BLE001 - the map is optional; say why it is missing
            notes.append(f"network map omitted: cannot read {scenario.get('network')}: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
            network = None
    data = RunData(path=run_dir, label=label or run_dir.name, scenario=scenario, kpis=kpis,
                   manifest=manifest, chlorine=chlorine, measured=measured, injection=injection,
                   band=band, safety_zone=safety_zone_range(sz)[1] if sz is not None else 0.0,
                   faults=[], states=_states(run_dir), zones=_zones(run_dir), network=network,
                   notes=notes, cooperation=_cooperation(run_dir))
    data.faults = _faults(scenario, data.duration_h)
    data.baseline = _baseline(run_dir, baseline, chlorine.ids)
    data.display_dir = display_dir or run_dir
    if network is not None and boo:
        try:
            zones, data.critical_pipes = facts or partition_facts(scenario, network)
        except DwqcError as exc:
            notes.append(f"zones and critical pipes omitted: {exc.one_line()}")
        else:
            if data.zones is None:
                data.zones = zones
    if data.zones is None and data.states is not None:
        data.zones = zones_from_state_names(list(dict.fromkeys(data.states["zone"])), boo)
    return data


def zones_from_state_names(zones: list[str], boosters: list[str]) -> dict[str, list[str]] | None:
    """Zones named by their boosters joined with '+' (as the RFMPC's states.parquet names them)
    -> zone -> those booster nodes; None when the names are not of that form."""
    out = {}
    bset = set(boosters)
    for z in zones:
        parts = [p.strip() for p in str(z).split("+")]
        if not parts or not all(p in bset for p in parts):
            return None
        out[str(z)] = parts
    return out or None


def event_tables(kpis: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Every list-of-records KPI whose key mentions events or switching (fault_events,
    switching_events, ...), key -> rows."""
    out = {}
    for key, value in kpis.items():
        if ("event" in key or "switch" in key) and isinstance(value, list) and value \
                and all(isinstance(v, dict) for v in value):
            out[key] = value
    return out
