"""The controller protocol, what a controller hands back after the run, and the baselines
(``none``, ``constant``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dwqc_cli.config.models import Scenario


class Controller(Protocol):
    """One block of the loop (do-mpc style). ``stats`` is merged into the run's KPIs
    (``solver``); :meth:`outputs`, called once after the run, gives its records."""

    drives_boosters: bool

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray | None: ...

    def outputs(self) -> "ControllerOutputs": ...


@dataclass
class ControllerOutputs:
    """What a controller hands back after the run, written once by the pipeline.

    ``tables``: file name -> (DataFrame, parquet metadata); ``documents``: file name -> JSON
    object; ``kpis``: entries for kpis.json's top level; ``solver``: entries for its
    ``solver`` block; ``warnings``: for the CLI, kpis.json and the manifest."""

    tables: dict = field(default_factory=dict)
    documents: dict = field(default_factory=dict)
    kpis: dict = field(default_factory=dict)
    solver: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


@dataclass
class NoControl:
    """The .inp's own sources act as they are (uncontrolled baseline)."""

    drives_boosters: bool = False
    stats: dict = field(default_factory=dict)

    def make_step(self, time_s: float, measurements: Any) -> None:
        return None

    def outputs(self) -> ControllerOutputs:
        return ControllerOutputs()


@dataclass
class ConstantControl:
    """Every booster held at ``values`` (mg/L)."""

    values: np.ndarray
    drives_boosters: bool = True
    stats: dict = field(default_factory=dict)

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray:
        return self.values

    def outputs(self) -> ControllerOutputs:
        return ControllerOutputs()
