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
    batch       scenario expansion on Dask
"""

__version__ = "0.1.0"
