"""What a controller is built from: the typed outputs of the stages before it.

The pipeline (:mod:`dwqc_cli.pipeline`) runs the stages in order and hands the controller
factory (:func:`dwqc_cli.control.build_controller`) a :class:`ControllerInputs`; no controller
fetches a stage itself. Which inputs a controller type reads is its registration's
:func:`~dwqc_cli.control.registry.needs`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path



@dataclass(frozen=True)
class StateInfo:
    """What the partition stage says about one operational state."""

    name: str
    faults: frozenset
    controls: dict            # booster -> monitored nodes it controls
    influence: dict           # booster -> nodes it has an impact on
    zone_state: dict          # booster -> normal | disturbed | emergency
    uncontrolled: list = field(default_factory=list)
    disconnected: list = field(default_factory=list)   # nodes cut off from every source at
    #                                                    some time of the state


def states_from_partition(result) -> list[StateInfo]:
    """:class:`StateInfo` of every operational state a
    :class:`dwqc_cli.partition.PartitionResult` could analyse (normal first)."""
    out = []
    for sp_ in result.states:
        if sp_.error:
            continue
        out.append(StateInfo(name=sp_.name, faults=frozenset(sp_.active_faults),
                             controls={b: list(v) for b, v in sp_.controls.items()},
                             influence={b: list(v) for b, v in sp_.impact.items()},
                             zone_state=dict(sp_.zone_state), uncontrolled=list(sp_.uncontrolled),
                             disconnected=list(getattr(sp_, "disconnected", []) or [])))
    return out


@dataclass(frozen=True)
class Plan:
    """A feedforward plan (``controller.feedforward: plant_schedule``): ``u`` (K, B) booster
    values per control step, scenario booster order, mg/L (MASS boosters mg/min); ``y`` (K+1, M) their EPANET
    chlorine at the monitored nodes (scenario order, row k = time k dt), mg/L; ``source``: which
    schedule it is (:mod:`dwqc_cli.planning.replay`); ``y_constant`` (K+1, M) the same plant's
    chlorine with every booster at its initial value (constant dosing), mg/L, or None;
    ``u_model`` (K, B) what the identified model's inputs were when the plan was played: ``u``,
    except where a SETPOINT booster passed a higher inflow on (its outlet), or None (``u``).
    The QPs anchor their moves (model inputs) at ``u_model``; the plan played is ``u``.
    ``shown``: what each candidate held on the nominal plant, and under the declared plant
    faults (:meth:`dwqc_cli.planning.replay.PlantReach.summary`), or None."""

    u: object
    y: object
    source: str
    y_constant: object = None
    u_model: object = None
    shown: dict | None = None

    def kpis(self) -> dict:
        """kpis.json ``feedforward``: which schedule, what it is for, and (with declared plant
        faults) what each candidate held fault-free and under them."""
        out = {"plan": self.source,
               "note": "the fault-free state's QPs anchor the boosters at this schedule "
                       "(weights.u) and track its EPANET response; it was played on the "
                       "nominal plant before the run"}
        shown = self.shown or {}
        if "node_steps_held_under_declared_faults" in shown:
            out["node_steps_held"] = {
                "fault_free": shown["node_steps_held_in_window"],
                "under_declared_faults": shown["node_steps_held_under_declared_faults"]}
        return out

    def in_model_order(self, n_inputs: int, to_model) -> "np.ndarray":
        """The plan in a model's booster order.

        Parameters
        ----------
        n_inputs : int
            The model's booster count.
        to_model : array of int
            ``to_model[i]``: the model column of the scenario's booster i.

        Returns
        -------
        np.ndarray
            (K, n_inputs) mg/L (MASS boosters mg/min); columns of no scenario booster 0.
        """
        import numpy as np
        u = np.asarray(self.u, float)
        out = np.zeros((u.shape[0], n_inputs))
        out[:, np.asarray(to_model, dtype=np.int64)] = u
        return out


@dataclass(frozen=True)
class ControllerInputs:
    """Stage outputs for the controller factory.

    ``models``: {state name: StateModel}, normal first (identification); ``states``: the
    partition of every operational state; ``predicted``: {frozenset(faults): HydraulicRecord}
    of the predicted hydraulics (the residual fault detector compares flows with them);
    ``safety_zone``: mg/L per monitored node, as resolved once
    (:func:`dwqc_cli.control.safety.resolve_safety_zone`); ``warnings``: what resolving said;
    ``cache_dir``: where the controller may keep verified data (offline feasible sets);
    ``plan``: the feedforward plan (:class:`Plan`) or None."""

    models: dict = field(default_factory=dict)
    states: list = field(default_factory=list)
    predicted: dict | None = None
    safety_zone: dict = field(default_factory=dict)
    warnings: tuple = ()
    cache_dir: Path | None = None
    plan: Plan | None = None

    @property
    def normal(self) -> StateInfo | None:
        """The fault-free state's partition (None when the partition could not analyse it)."""
        return next((s for s in self.states if not s.faults), None)
