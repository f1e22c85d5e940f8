"""dwqc — keeps chlorine residuals in drinking-water networks inside their band, through faults.

Data flows one way through the subpackages:

    config      scenario YAML -> frozen pydantic models
    plant       the only EPANET importer: network facts, stepwise plant, faults, hydraulics runs
    hydraulics  predicted hydraulics per operational state (cached)
    partition   forward-tracking path analysis, controllability, zones, critical pipes
    identify    experiments and set-membership models per state
    control     controllers (baselines, RFMPC, supervisor, soft switching)
    solver      the only OSQP importer
    simulate    the closed loop and its recorder
    results     run directory, tables, KPIs, report
    pipeline    the stages above, sequenced for one run
    batch       scenario expansion on Dask
    api         one function per stage (what the CLI and notebooks call)

In a notebook::

    import dwqc_cli as dwqc
    res = dwqc.run("scenarios/pipe17_break.yaml", overrides={"controller.safety_zone": 0.02})
    res.node["chlorine_mg_L"][["9", "12"]].plot()      # wide frame: index time_s, node columns
    res.kpis["in_band_fraction_overall"]
    res.save("runs/my_run")                            # the CLI's run directory
"""

from dwqc_cli._version import __version__

_API = ("run", "load", "validate", "simulate", "report", "batch", "partition", "identify",
        "models_for", "scenario_new")
_CONTROL = ("Controller", "ControllerOutputs", "ControllerSettings", "ControllerType",
            "register_controller")

__all__ = ["__version__", *_API, *_CONTROL]


def __getattr__(name: str):
    # the library API, imported on first use (``import dwqc_cli`` stays cheap for the CLI)
    if name in _API:
        from dwqc_cli import api
        return getattr(api, name)
    if name == "ControllerSettings":
        from dwqc_cli.config.models import ControllerSettings
        return ControllerSettings
    if name in _CONTROL:
        from dwqc_cli import control
        return getattr(control, name)
    raise AttributeError(f"module 'dwqc_cli' has no attribute {name!r}")
