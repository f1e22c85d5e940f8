"""Planning: what the boosters can hold, and with what schedule, before any controller runs.

Between identification and control (data flows one way: identified models -> planning ->
controllers). One question, which node-steps the boosters can hold in band and with what
schedule, answered on two maps of one plant:

- :mod:`.lp`: the joint LP on the identified model (least violation, reweighted; optionally
  a tier that prices room inside the band), ``joint_reach``;
- :mod:`.replay`: that LP's schedule replayed on EPANET and corrected once (``plant_reach``),
  which is the feedforward plan the MPC follows;
- :mod:`.faults`: the scenario's declared plant faults replayed at every start over the
  window, so that the plan is also judged on the days a fault comes;
- :mod:`.clairvoyant`: the same two-stage LP on EPANET's own response map of the scenario's
  plant (the clairvoyant yardstick);
- :mod:`.service`: per node, what the above say is within reach (``serviceability``) and the
  records kpis.json and the report show;
- :mod:`.values`: each booster's anchor value (``initial_values``).

Bands and the evaluation window as arrays are :mod:`dwqc_cli.config.bands`; playing a schedule
on the plant is :func:`dwqc_cli.plant.responses.run_schedule` (each schedule played once per
pipeline run).
"""

from dwqc_cli.planning.values import initial_values

__all__ = ["initial_values"]
