"""The controller protocol, what a controller hands back after the run, and the baselines
(``none``, ``constant``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dwqc_cli.config.models import Scenario


class Controller(Protocol):
    """The public controller protocol: one block of the closed loop (do-mpc style).

    Every control step (``time.control_step``, 5 min by default) the loop hands the controller
    what the plant's sensors show and applies what it answers for the next step; EPANET then
    runs the network to the next control time. Built-in controllers and your own follow the
    same protocol, so a controller of yours gets the same KPIs (kpis.json), constant-dosing and
    uncontrolled baselines, report, run directory, batch runs and CI gate as RFMPC. Use it
    in a scenario as ``controller: {type: python, object: "package.module:Class" or
    "file.py:Class", settings: {...}}`` (the class is built as ``Class(scenario, network,
    inputs, **settings)``, or ``Class.build(...)`` when it has one), or pass an object to
    ``dwqc_cli.run(..., controller=obj)``. Its answers are guarded: values outside a booster's
    ``[u_min, u_max]`` are clipped and a non-finite or misshapen answer holds the last values
    (kpis.json ``solver.external_clipped_steps`` / ``external_rejected_steps``). A worked
    example: ``examples/my_controller.py``; the guide: ``docs/own_controller.md``.

    Attributes
    ----------
    drives_boosters : bool
        True (the default for your own controllers when the attribute is missing): dwqc sets
        each booster's source to the value :meth:`make_step` returns. False: the .inp's own
        sources act untouched (the uncontrolled baseline).
    stats : dict, optional
        Counters and timings; plain values (str, int, float, bool, None) are copied into
        kpis.json ``solver`` after the run.
    label : str, optional
        Display name (kpis.json ``controller_label``, the report).

    Class attributes read when the class is named in a scenario (``type: python``):
    ``Settings`` (a pydantic model validating ``controller.settings``; its errors name the
    field) and ``needs`` (stage outputs the constructor's ``inputs`` should carry, a subset
    of ``{"partition", "models", "hydraulics", "plan"}``; e.g. ``needs = ("partition",)``
    gives ``inputs.normal.controls``, booster -> the monitored nodes it controls). An object
    passed to ``dwqc_cli.run(..., controller=obj)`` may have ``setup(scenario, network,
    inputs)``: it is called once before the run, with the stage outputs ``needs`` names.
    """

    drives_boosters: bool

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray | None:
        """The booster values for the step starting at ``time_s``.

        Parameters
        ----------
        time_s : float
            Simulated time, s from the run's start (0, control_step, 2 control_step, ...).
        measurements : dwqc_cli.plant.Measurements
            What the plant shows at ``time_s``. ``chlorine``: the sensors' readings at the
            monitored nodes, mg/L, in ``scenario.monitored_ids`` order, sensor faults applied
            (NaN while a sensor drops out: handle it); ``flow``: measured link flows in the
            network's flow units (``network.link_ids`` order); ``pressure``, ``head``,
            ``demand``, ``node_quality``: per node (``network.node_ids`` order); ``injection``:
            what each booster applied over the step that ended at ``time_s``. The plant's true
            values (``chlorine_true``, ``flow_true``, ``pressure_true``) are there for
            yardsticks; a controller a utility could run reads only the measured ones.

        Returns
        -------
        numpy.ndarray or None
            One value per booster in ``scenario.booster_ids`` order: the set-point (mg/L) of a
            SETPOINT booster, the dose added (mg/L) of a FLOWPACED one, mg/min for MASS. None
            leaves the plant's sources as they are for this step.
        """
        ...

    def outputs(self) -> "ControllerOutputs":
        """Optional: what the controller hands back once, after the run (tables, documents,
        kpis.json entries, warnings); see :class:`ControllerOutputs`."""
        ...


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
