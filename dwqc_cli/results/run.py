"""One run's results in memory (:class:`RunResults`) and its run directory, written once.

``RunResults`` is what :func:`dwqc_cli.run` returns in a notebook: WNTR-style wide frames
``results.node["chlorine_mg_L"]`` (index ``time_s`` in s, one column per node id) and
``results.link["flow"]`` (the network's flow units, + in the link's direction), the KPIs
(``results.kpis``, exactly what kpis.json holds) and ``results.save(dir)``, which writes the
run directory the CLI writes: timeseries.parquet (+ .csv), kpis.json, scenario.resolved.yaml,
the controller's records, baseline.parquet, report.html and manifest.json, staged in a hidden
directory and swapped into place (:class:`~dwqc_cli.results.rundir.RunDirectory`).
"""

from __future__ import annotations

import json
import platform
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dwqc_cli._version import __version__
from dwqc_cli.config import dump_scenario
from dwqc_cli.config.schema import SCHEMA_PATH
from dwqc_cli.plant import epanet_version, file_sha256
from dwqc_cli.results.kpis import compute_kpis
from dwqc_cli.io.jsonsafe import strict_json
from dwqc_cli.results.rundir import RunDirectory
from dwqc_cli.results.tables import (BASELINE, baseline_bytes, parquet_bytes, timeseries_frame,
                                     timeseries_metadata)

def _wide(times: np.ndarray, values: np.ndarray, ids) -> pd.DataFrame:
    df = pd.DataFrame(np.asarray(values, dtype=float), columns=list(ids),
                      index=pd.Index(np.asarray(times, dtype=float), name="time_s"))
    df.columns.name = "element"
    return df


@dataclass
class RunResults:
    """A finished closed-loop run (see the module docstring).

    ``record``: the loop's :class:`~dwqc_cli.simulate.RunRecord`; ``kpis``: kpis.json's content;
    ``outputs``: the controller's records (:class:`~dwqc_cli.control.ControllerOutputs`);
    ``baseline``: the uncontrolled run of the same plant (None for ``controller: none``);
    ``loaded``: the scenario as loaded; ``stages_s``: wall time per pipeline stage."""

    loaded: Any
    network: Any
    record: Any
    kpis: dict
    outputs: Any
    baseline: Any = None
    stages_s: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)     # dotted keys applied over the file

    @property
    def scenario(self):
        return self.loaded.scenario

    @property
    def warnings(self) -> tuple[str, ...]:
        """The run's warnings: controller (infeasible steps, inactive boosters, safety zone),
        unserved nodes and model misfits."""
        return tuple(self.outputs.warnings)

    @property
    def node(self) -> dict[str, pd.DataFrame]:
        """Wide node frames: ``chlorine_mg_L`` (recorded nodes: monitored and boosters, or all),
        ``chlorine_measured_mg_L`` (monitored nodes, as the controller read them),
        ``injection_mg_L`` (boosters; mg/min for MASS boosters) and ``pressure`` (psi or m)."""
        r, sc = self.record, self.record.scenario
        return {"chlorine_mg_L": _wide(r.times, r.node_quality, r.quality_nodes),
                "chlorine_measured_mg_L": _wide(r.times, r.chlorine_measured, sc.monitored_ids),
                "injection_mg_L": _wide(r.times, r.injection, sc.booster_ids),
                "pressure": _wide(r.times, r.pressure, r.network.node_ids)}

    @property
    def link(self) -> dict[str, pd.DataFrame]:
        """Wide link frames: ``flow`` in the network's flow units (``units['flow']``)."""
        r = self.record
        return {"flow": _wide(r.times, r.flow, r.network.link_ids)}

    @property
    def units(self) -> dict[str, str]:
        net = self.record.network
        return {"chlorine_mg_L": "mg/L", "chlorine_measured_mg_L": "mg/L",
                "injection_mg_L": "mg/L (MASS boosters: mg/min)", "pressure": net.pressure_units,
                "flow": net.flow_units, "time_s": "s"}

    def save(self, directory: str | Path, *, csv: bool | None = None,
             report: bool | None = None) -> Path:
        """Write the run directory (what ``dwqc simulate --out DIR`` writes) and return it."""
        from dwqc_cli.io import check_output_target
        return write_run_directory(self, check_output_target(Path(directory)), csv=csv,
                                   report=report)


def write_run_directory(res: RunResults, target: Path, *, csv: bool | None = None,
                        report: bool | None = None) -> Path:
    """The run directory of ``res`` at ``target`` (already checked as a safe target)."""
    sc, rec = res.scenario, res.record
    stages = dict(res.stages_s)
    t0 = time.perf_counter()
    with RunDirectory(target) as rd:
        df = timeseries_frame(rec)
        rd.write_bytes("timeseries.parquet",
                       parquet_bytes(df, timeseries_metadata(rec, dwqc_version=__version__)))
        if sc.outputs.csv if csv is None else csv:
            rd.write_text("timeseries.csv", df.to_csv(index=False))
        rd.write_text("kpis.json", strict_json(res.kpis, indent=2) + "\n")
        rd.write_text("scenario.resolved.yaml",
                      "# yaml-language-server: $schema=" + str(SCHEMA_PATH) + "\n"
                      + dump_scenario(sc.model_copy(update={"time": sc.time.model_copy(
                          update={"duration": float(rec.times[-1])})})))
        for name, (frame, meta) in res.outputs.tables.items():
            rd.write_bytes(name, parquet_bytes(frame, meta))
        for name, doc in res.outputs.documents.items():
            rd.write_text(name, strict_json(doc, indent=1) + "\n")
        if res.baseline is not None:
            rd.write_bytes(BASELINE, baseline_bytes(res.baseline, compute_kpis(res.baseline)))
        stages["write_s"] = time.perf_counter() - t0
        if sc.outputs.report if report is None else report:
            t1 = time.perf_counter()
            from dwqc_cli.results.report import write_report
            from dwqc_cli.results.report_data import cached_partition_facts
            write_report([rd.staging], rd.path("report.html"), record=rec, kpis=res.kpis,
                         baseline=res.baseline,
                         facts=cached_partition_facts(res.loaded, res.network))
            stages["report_s"] = time.perf_counter() - t1
        manifest = {
            "dwqc_version": __version__,
            "epanet_version": epanet_version(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "command": sys.argv,
            "overrides": res.overrides,
            "inputs": {**res.loaded.hashes, str(res.network.path): file_sha256(res.network.path)},
            "stages_s": stages,
            # the run's own stages (a later save() in a notebook does not count the idle time)
            "wall_s": float(sum(stages.values())),
            "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "plant_warnings": rec.warnings[:50],
            "controller_warnings": list(res.warnings)[:50],
        }
        rd.write_text("manifest.json", strict_json(manifest, indent=2) + "\n")
        return rd.commit()


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))
