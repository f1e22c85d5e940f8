"""dwqc — keeps chlorine residuals in drinking-water networks inside their band, through faults.

Data flows one way through the subpackages:

    config      scenario YAML -> frozen pydantic models
    plant       the only EPANET importer: network facts, stepwise plant, faults, hydraulics runs
    hydraulics  predicted hydraulics per operational state (cached)
    partition   forward-tracking path analysis, controllability, zones, critical pipes
    identify    experiments and set-membership models per state
    planning    what the boosters can hold, and the feedforward plan (joint LP, EPANET replay)
    control     controllers (baselines, RFMPC, supervisor, soft switching, governor)
    solver      the only OSQP importer
    simulate    the closed loop and its recorder
    results     run directory, tables, KPIs, report
    pipeline    the stages above, sequenced for one run
    batch       scenario expansion on Dask
    operation   the controller on live measurements (Advisor), schedules out to EPANET
    api         one function per stage (what the CLI and notebooks call)

In a notebook::

    import dwqc_cli as dwqc
    res = dwqc.run("scenarios/pipe17_break.yaml", overrides={"controller.safety_zone": 0.02})
    res.node["chlorine_mg_L"][["9", "12"]].plot()      # wide frame: index time, node columns
    res.plot_chlorine(["9"])                           # with the band, faults, baselines
    res.kpis["in_band_fraction_overall"]
    res.save("runs/my_run")                            # the CLI's run directory

Your own controller follows :class:`dwqc_cli.Controller` (``make_step(time_s, measurements)``
-> one value per booster; ``measurements`` is a :class:`dwqc_cli.Measurements`): name it in a
scenario (``controller: {type: python, object: "file.py:Class"}``) or pass it as
``dwqc.run(..., controller=obj)``; see ``docs/own_controller.md``.

On a live network (``dwqc advise``)::

    adv = dwqc.Advisor("scenarios/normal.yaml", "state/")
    sp = adv.step("2025-05-01T10:05:00", "scada/latest.csv")   # set-points, mg/L
"""

import time as _time

STARTED_S = _time.perf_counter()      # when dwqc was first imported (the CLI's startup stage)

from dwqc_cli._version import __version__  # noqa: E402

_API = ("run", "load", "validate", "simulate", "report", "batch", "partition", "identify",
        "models_for", "scenario_new", "advise", "export")
_CONTROL = ("Controller", "ControllerOutputs", "ControllerSettings", "ControllerType",
            "register_controller", "Measurements")

__all__ = ["__version__", "Advisor", *_API, *_CONTROL]


def __getattr__(name: str):
    # the library API, imported on first use (``import dwqc_cli`` stays cheap for the CLI)
    if name in _API:
        from dwqc_cli import api
        return getattr(api, name)
    if name == "Advisor":
        from dwqc_cli.operation import Advisor
        return Advisor
    if name == "ControllerSettings":
        from dwqc_cli.config.models import ControllerSettings
        return ControllerSettings
    if name == "Measurements":
        from dwqc_cli.plant import Measurements
        return Measurements
    if name in _CONTROL:
        from dwqc_cli import control
        return getattr(control, name)
    raise AttributeError(f"module 'dwqc_cli' has no attribute {name!r}")
