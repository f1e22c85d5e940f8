"""One run's results in memory (:class:`RunResults`) and its run directory, written once.

``RunResults`` is what :func:`dwqc_cli.run` returns in a notebook: WNTR-style wide frames
``results.node["chlorine_mg_L"]`` and ``results.link["flow"]``, indexed by a
``TimedeltaIndex`` named ``time`` (time since the start of the run), one column per element
under the .inp's text ids (:mod:`dwqc_cli.results.frames`); ``results.monitored`` /
``results.boosters`` (the monitored nodes' chlorine, the boosters' set values),
``results.band``, and the same frames for the uncontrolled run (``results.baseline``) and the
constant-dosing yardstick (``results.constant``); ``results.plot_chlorine(...)`` /
``results.plot_boosters(...)``; the KPIs (``results.kpis``, exactly what kpis.json holds) and
``results.save(dir)``, which writes the run directory the CLI writes: timeseries.parquet
(+ .csv), kpis.json, scenario.resolved.yaml, the controller's records, baseline.parquet,
report.html and manifest.json, staged in a hidden directory and swapped into place
(:class:`~dwqc_cli.results.rundir.RunDirectory`).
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

from dwqc_cli._version import __version__
from dwqc_cli.config import dump_scenario
from dwqc_cli.config.schema import SCHEMA_PATH
from dwqc_cli.plant import epanet_version, file_sha256
from dwqc_cli.results.kpis import compute_kpis
from dwqc_cli.io.jsonsafe import strict_json
from dwqc_cli.results.frames import RunFrames
from dwqc_cli.results.rundir import RunDirectory
from dwqc_cli.results.tables import (BASELINE, baseline_bytes, parquet_bytes, timeseries_frame,
                                     timeseries_metadata)


@dataclass
class RunResults:
    """A finished closed-loop run (see the module docstring).

    ``record``: the loop's :class:`~dwqc_cli.simulate.RunRecord`; ``kpis``: kpis.json's content;
    ``outputs``: the controller's records (:class:`~dwqc_cli.control.ControllerOutputs`);
    ``baseline_record`` / ``constant_record``: the uncontrolled run and the constant-dosing run
    of the same plant (None where not run: ``controller: none``, the yardsticks themselves);
    ``loaded``: the scenario as loaded; ``stages_s``: wall time per pipeline stage.

    The frames (``node``, ``link``, ``monitored``, ``boosters``, ``roles``, ``band``,
    ``faults``, ``units``) and the ``plot_*`` helpers are those of
    :class:`~dwqc_cli.results.frames.RunFrames` over ``record``."""

    loaded: Any
    network: Any
    record: Any
    kpis: dict
    outputs: Any
    baseline_record: Any = None
    stages_s: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)     # dotted keys applied over the file
    constant_record: Any = None

    @property
    def scenario(self):
        return self.loaded.scenario

    @property
    def warnings(self) -> tuple[str, ...]:
        """The run's warnings: controller (infeasible steps, inactive boosters, safety zone),
        unserved nodes and model misfits."""
        return tuple(self.outputs.warnings)

    @property
    def frames(self) -> RunFrames:
        """The controlled run's frames (:class:`~dwqc_cli.results.frames.RunFrames`)."""
        return RunFrames(self.record, "controlled")

    @property
    def baseline(self) -> RunFrames | None:
        """The uncontrolled run's frames (the .inp's sources as they are), or None."""
        rec = self.baseline_record
        return RunFrames(rec, "uncontrolled") if rec is not None else None

    @property
    def constant(self) -> RunFrames | None:
        """The constant-dosing run's frames (every booster at its initial value), or None."""
        rec = self.constant_record
        return RunFrames(rec, "constant dosing") if rec is not None else None

    # the controlled run's frames (RunFrames documents each)
    node = property(lambda self: self.frames.node, doc=RunFrames.node.__doc__)
    link = property(lambda self: self.frames.link, doc=RunFrames.link.__doc__)
    monitored = property(lambda self: self.frames.monitored, doc=RunFrames.monitored.__doc__)
    boosters = property(lambda self: self.frames.boosters, doc=RunFrames.boosters.__doc__)
    roles = property(lambda self: self.frames.roles, doc=RunFrames.roles.__doc__)
    band = property(lambda self: self.frames.band, doc=RunFrames.band.__doc__)
    faults = property(lambda self: self.frames.faults, doc=RunFrames.faults.__doc__)
    units = property(lambda self: self.frames.units, doc=RunFrames.units.__doc__)

    def plot_chlorine(self, nodes=None, ax=None, *, compare: bool = True, **kw):
        """Chlorine at ``nodes`` (default: the monitored nodes) against time, mg/L, with the
        band and the fault windows; ``compare``: the uncontrolled and constant-dosing runs
        too (grey). Returns the matplotlib axes (see
        :meth:`~dwqc_cli.results.frames.RunFrames.plot_chlorine`)."""
        others = [f for f in (self.baseline, self.constant) if f is not None] if compare else []
        return self.frames.plot_chlorine(nodes, ax, others=others, **kw)

    def plot_boosters(self, boosters=None, ax=None):
        """The boosters' set values against time; returns the matplotlib axes."""
        return self.frames.plot_boosters(boosters, ax)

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
        if res.baseline_record is not None:
            rd.write_bytes(BASELINE, baseline_bytes(res.baseline_record,
                                                    compute_kpis(res.baseline_record)))
        stages["write_s"] = time.perf_counter() - t0
        if sc.outputs.report if report is None else report:
            t1 = time.perf_counter()
            from dwqc_cli.results.report import write_report
            from dwqc_cli.results.report_data import cached_partition_facts
            write_report([rd.staging], rd.path("report.html"), record=rec, kpis=res.kpis,
                         baseline=res.baseline_record,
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
