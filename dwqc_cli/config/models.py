"""Scenario models (pydantic v2, frozen, unknown keys rejected).

Units: chlorine in mg/L, times in seconds (strings like '10:00' or '5 min' accepted on input),
flows and emitter coefficients in the network's own flow units. Node and link ids are the
.inp's ids, always strings.

The file is long because the scenario is one schema, read top to bottom (``dwqc schema``).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, Union

from pydantic import Discriminator, Field, SerializeAsAny, Tag, field_validator, model_validator
from pydantic.json_schema import SkipJsonSchema

from dwqc_cli.config.base import Id, Strict, _to_str_id  # noqa: F401  (re-exported)
from dwqc_cli.config.faults import (PLANT_FAULTS, BoosterFailure, BreakOutflow,  # noqa: F401
                                    Fault, PipeBreak, PipeLeak, PumpFailure, SensorFault,
                                    ValveFault, _Fault)
from dwqc_cli.config.units import Seconds


class Band(Strict):
    """A chlorine band [low, high] in mg/L."""

    low: float = Field(0.25, ge=0, description="lower bound, mg/L")
    high: float = Field(0.35, ge=0, description="upper bound, mg/L")

    @model_validator(mode="before")
    @classmethod
    def _from_pair(cls, value: Any) -> Any:
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                raise ValueError("a band is [low, high] in mg/L")
            return {"low": value[0], "high": value[1]}
        return value

    @model_validator(mode="after")
    def _ordered(self) -> "Band":
        if self.low >= self.high:
            raise ValueError(f"band low {self.low} must be below high {self.high} mg/L")
        return self


class TimeSettings(Strict):
    duration: Seconds | None = Field(None, description="simulated time; default the .inp's duration")
    control_step: Seconds = Field(300.0, gt=0, description="control (sampling) step, s; 5 min default")


class Booster(Strict):
    """A chlorine booster: an EPANET source whose strength the controller sets each control step.

    SETPOINT: u is the concentration leaving the node (mg/L). FLOWPACED: u is the dose added to
    the inflow (mg/L). MASS: u is a mass rate (mg/min)."""

    node: Id
    type: Literal["SETPOINT", "FLOWPACED", "MASS"] = Field(
        "SETPOINT", description="EPANET source type: SETPOINT (u = the concentration leaving the "
        "node, mg/L), FLOWPACED (u = a dose added to the inflow, mg/L) or MASS (u = mg/min)")
    u_min: float = Field(0.0, ge=0, description="lower injection bound")
    u_max: float = Field(1.0, ge=0, description="upper injection bound")
    initial: float | None = Field(None, ge=0, description="value at t=0; default the .inp's source strength or u_min")

    _node = field_validator("node", mode="before")(_to_str_id)

    @model_validator(mode="before")
    @classmethod
    def _from_id(cls, value: Any) -> Any:
        if isinstance(value, (str, int)) and not isinstance(value, bool):
            return {"node": value}
        return value

    @model_validator(mode="after")
    def _bounds(self) -> "Booster":
        if self.u_min > self.u_max:
            raise ValueError(f"booster {self.node}: u_min {self.u_min} exceeds u_max {self.u_max}")
        if self.initial is not None and not self.u_min <= self.initial <= self.u_max:
            raise ValueError(
                f"booster {self.node}: initial {self.initial} outside [u_min, u_max] = "
                f"[{self.u_min}, {self.u_max}]")
        return self


class Monitored(Strict):
    """A monitored node; ``band`` overrides the scenario's default band."""

    node: Id
    band: Band | None = Field(None, description="this node's band, mg/L; default the "
                              "scenario's band")

    _node = field_validator("node", mode="before")(_to_str_id)

    @model_validator(mode="before")
    @classmethod
    def _from_id(cls, value: Any) -> Any:
        if isinstance(value, (str, int)) and not isinstance(value, bool):
            return {"node": value}
        return value


class Evaluation(Strict):
    """KPI window; defaults to [6 h, 30 h] clipped to the duration."""

    start: Seconds | None = Field(None, description="start of the KPI window; default 6 h "
                                  "(a quarter of shorter runs)")
    end: Seconds | None = Field(None, description="end of the KPI window; default 30 h or the "
                                "end of the run")


# --------------------------------------------------------------------------- controllers

DEFAULT_SAFETY_ZONE_MG_L = 0.03   # thesis 6.3: the band tightened by 0.03 mg/L each side
DEFAULT_MOVE_SPAN_S = 7200.0      # a free move every 2 h after the head (benchmark scenarios)

class ControllerSettings(Strict):
    """Base of every controller type's settings. What a type *is* is said here, once, as class
    facts: ``label`` (its display name), ``yardstick`` (a baseline itself, so a run of it gets
    no constant-dosing comparison) and ``acts`` (it sets the boosters from the monitored nodes,
    so the scenario needs both). How a type is built is its registration
    (:func:`dwqc_cli.control.registry.register_controller`)."""

    label: ClassVar[str] = ""
    yardstick: ClassVar[bool] = False
    acts: ClassVar[bool] = True


class NoneSettings(ControllerSettings):
    """No control: the .inp's own sources act as they are (the uncontrolled baseline)."""

    label: ClassVar[str] = "no control"
    yardstick: ClassVar[bool] = True
    acts: ClassVar[bool] = False
    type: Literal["none"] = Field("none", description="no control")


class ConstantSettings(ControllerSettings):
    """Every booster held at a constant value (``values`` per node, else its ``initial``)."""

    label: ClassVar[str] = "constant dosing"
    yardstick: ClassVar[bool] = True
    acts: ClassVar[bool] = False
    type: Literal["constant"] = Field("constant", description="constant dosing")
    values: dict[str, float] = Field(default_factory=dict, description="booster node -> value "
                                     "held (mg/L; mg/min for MASS); default its initial value")


class PISettings(ControllerSettings):
    """Per-booster PI on the worst (lowest-margin) monitored node of its zone."""

    label: ClassVar[str] = "PI"
    type: Literal["pi"] = Field("pi", description="one PI loop per booster")
    kp: float = Field(0.5, description="proportional gain, mg/L of injection per mg/L of error")
    ki_per_h: float = Field(0.5, description="integral gain per hour")
    reference: float | None = Field(None, description="target mg/L; default the band's midpoint")


class ClairvoyantSettings(ControllerSettings):
    """The clairvoyant yardstick: the best open-loop schedule for the scenario's own plant,
    knowing its future exactly, from EPANET's responses of that plant (one run per booster and
    move) and two LPs: least band violation, then least chlorine
    (:mod:`dwqc_cli.control.clairvoyant`)."""

    label: ClassVar[str] = "clairvoyant schedule"
    yardstick: ClassVar[bool] = True
    acts: ClassVar[bool] = False
    type: Literal["clairvoyant"] = Field("clairvoyant", description="the clairvoyant yardstick")
    move_every: Seconds = Field(3600.0, gt=0, description="one free move per booster this often "
                                "(s): 1 + boosters x moves EPANET runs")
    margin: float = Field(0.01, ge=0, description="mg/L: the chlorine stage keeps the band "
                          "shrunk by this where it can (EPANET's default quality tolerance)")
    active_margin: float = Field(0.005, ge=0, description="SETPOINT u >= replayed inflow + this")
    replay_rounds: int = Field(4, ge=0, description="LP-replay rounds after the first: each "
                               "replays the schedule in EPANET and corrects the next LP by the "
                               "map's error there and the SETPOINT boosters' inflows seen")


class Weights(Strict):
    tracking: float = Field(1.0, ge=0, description="weight on (y_ref - y)^2")
    du: float = Field(1.0, ge=0, description="lambda: weight on (delta u)^2")
    u: float = Field(0.05, ge=0, description="weight on (u - u_nominal)^2 per move block, "
                     "u_nominal = the booster's initial value: anchors boosters that no "
                     "monitored node needs, which would otherwise drift on a flat cost")
    u_fault: float | None = Field(
        None, ge=0, description="weight on (u - anchor)^2 in the QPs of a fault state, where "
        "the anchor is the plan's inputs (feedforward: plant_schedule; the plan was judged "
        "under the declared faults) or the initial values; default weights.u")
    nodes: dict[str, float] = Field(default_factory=dict, description="per-node tracking weight")
    chlorine: float = Field(30.0, gt=0, description="economic objective: cost of 1 mg/L on "
                            "every booster over the whole horizon, flow-weighted (normalised "
                            "mass); 30 keeps its gradient well above the solver tolerance and "
                            "its band multipliers below the exact penalty")

    def of_state(self, faulted: bool) -> float:
        """The input anchor's weight in a QP: ``u``, or in a fault state ``u_fault`` where
        set."""
        return float(self.u_fault if faulted and self.u_fault is not None else self.u)


class Switching(Strict):
    mode: Literal["auto", "soft", "hard"] = Field(
        "auto", description="auto: hard when robustly feasible sets intersect, else soft")
    steps: int = Field(2, ge=1, description="Ts: control steps over which omega ramps 0 -> 1")
    hold_steps: int = Field(1, ge=0, description="steps the last agreed trajectories are held")


class Cooperation(Strict):
    tolerance: float = Field(1e-4, gt=0, description="sweeps stop when the inputs move less "
                             "than this, mg/L")
    max_iterations: int = Field(20, ge=1, description="most cooperation sweeps per control step")
    relaxation: float = Field(0.5, gt=0, le=1, description="convex-combination weight of new iterate")
    prices: bool = Field(
        False, description="upstream agents add the downstream SETPOINT boosters' active-row prices "
        "(multipliers) to their cost: closer to the centralised optimum, more iterations")
    exchange: bool = Field(
        True, description="false: no exchange — every agent assumes the others hold their last "
        "applied values, one pass (the decentralised baseline, with the same agents and cost "
        "record)")
    coupled_inputs: bool = Field(
        False, description="an agent whose chlorine reaches a downstream SETPOINT booster's "
        "inflow (a coupled input constraint) also plans that booster, over its nodes and active "
        "rows, and applies only its own (Stewart et al. 2010): one sweep reaches the "
        "centralised optimum; the upstream QP grows by its downstream neighbours")
    compare_centralized: bool = Field(
        False, description="diagnostic: also solve the centralised QP each step and record the "
        "cost of the distributed plan against it (cooperation.parquet)")


class FaultDetection(Strict):
    mode: Literal["oracle", "residual"] = Field(
        "oracle", description="oracle: faults are known (after delay_steps); residual: detected "
        "from measured flows and pressures against the predicted ones")
    delay_steps: int = Field(1, ge=0, description="oracle: control steps until a fault is known")
    threshold: float = Field(0.05, gt=0, description="residual: relative flow/pressure residual")


class Governor(Strict):
    """Falls back, per booster, to its constant dosing (its ``initial``) when the run's record
    says the MPC does harm: over the last ``window`` a node the booster controls was out of band
    on the side the MPC pushed it (above with the MPC dosing more than the constant, or below
    with it dosing less) for at least ``share`` of the steps (:mod:`dwqc_cli.control.governor`)."""

    enabled: bool = Field(True, description="watch the MPC's record and fall back per booster")
    window: Seconds = Field(7200.0, gt=0, description="trailing record judged, s (2 h)")
    window_after_fault: Seconds = Field(1800.0, gt=0, description="the same after a known "
                                        "fault, where the evidence is the model's estimate of "
                                        "the constant against the measurements, s (30 min)")
    share: float = Field(0.75, gt=0, le=1, description="share of the window out of band on the "
                         "MPC's side that triggers a fallback")
    hold: Seconds = Field(7200.0, gt=0, description="first fallback's length, s; each further "
                          "fallback of the booster doubles it")
    max_hold: Seconds = Field(86400.0, gt=0, description="longest fallback, s")


class Emergency(Strict):
    strategy: Literal["off", "hold", "constant"] = Field(
        "off", description="boosters of a zone in emergency that control no node in the fault "
        "state and are cut off (they or their whole normal zone without a source, passing no "
        "water): off (no injection), hold (last value) or constant (value); the others keep "
        "serving (their zone QP, or their value when the emergency began)")
    value: float | None = Field(None, ge=0, description="for 'constant', mg/L")


class RFMPCSettings(ControllerSettings):
    """Robustly feasible MPC settings (thesis ch. 4-6).

    The defaults are the benchmark's working settings, not placeholders: 24 h horizons, moves
    every control step for the first 30 min and every 2 h after (about 18 free moves per
    booster instead of 288), the 0.03 mg/L safety zone; ``dwqc scenario new`` fits the horizon
    and blocking to a network's measured delays."""

    type: Literal["rfmpc"] = Field("rfmpc", description="robustly feasible MPC")
    mode: Literal["centralized", "decentralized", "distributed"] = Field(
        "distributed", description="one QP for all boosters, one per agent without exchange, or "
        "cooperating agents with fault management (DSSRFMPC)")
    prediction_horizon: Seconds = Field(86400.0, gt=0, description="Hp, s (24 h)")
    control_horizon: Seconds = Field(86400.0, gt=0, description="Hc, s (24 h)")
    move_blocking: int | None = Field(
        None, ge=1, description="control steps per free move after the head; default: 2 h of "
        "control steps (12 moves over a 24 h horizon)")
    head_blocking: int = Field(1, ge=0, description="control steps per free move over the head "
                               "of the horizon (0: move_blocking throughout)")
    head_span: Seconds = Field(1800.0, ge=0, description="length of that head (s): finer moves "
                               "where the next decisions are made, coarse ones after")
    weights: Weights = Field(default_factory=Weights, description="cost weights")
    objective: Literal["tracking", "economic"] = Field(
        "tracking", description="tracking: (y_ref - y)^2 + lambda (du)^2 (the thesis); economic: "
        "the chlorine injected (mass, from the predicted flows through the boosters) + lambda "
        "(du)^2, the tightened band as soft constraints with the same exact penalty")
    reference: float | None = Field(None, description="y_ref mg/L; default band midpoint")
    feedforward: Literal["none", "plant_schedule"] = Field(
        "none", description="none: weights.u anchors each booster at its initial value and the "
        "tracking reference is `reference` (the thesis); plant_schedule: before the run, the "
        "best joint schedule shown on the nominal plant (the joint LP's, or the same corrected "
        "by EPANET replays, or the initial values if they hold more) is each booster's anchor "
        "and its EPANET response, clipped into the tightened band, the tracking reference "
        "(replacing `reference`) in the fault-free state's QPs; the MPC corrects around that "
        "plan with feedback (two degrees of freedom). Tracking objective only")
    safety_zone: float | Literal["auto"] = Field(
        DEFAULT_SAFETY_ZONE_MG_L, description="band tightening each side, mg/L, or 'auto' (per "
        "node, from the identified model's parameter bounds)")
    slack_penalty: float = Field(
        3.0, gt=0, description="exact-penalty weight per mg/L of band violation and slack block "
        "(must exceed the summed band multipliers of a block, O(1) for unit weights; larger slows "
        "the solver)")
    slack_blocking: int = Field(12, ge=1, description="control steps sharing one band slack per node")
    band_full: Seconds = Field(10800.0, ge=0, description="head of the horizon with band rows at "
                               "every control step (s)")
    band_every: Seconds = Field(1800.0, gt=0, description="spacing of the band rows after "
                                "band_full (s); fewer rows make each ADMM iteration cheaper "
                                "but need more of them (hourly rows: the same solve time)")
    active_margin: float = Field(0.005, ge=0, description="SETPOINT u >= predicted inflow + margin")
    feedback_gain: float = Field(1.0, gt=0, le=1, description="filter gain of the output-bias "
                                 "estimate (1: bias = measured - predicted each step)")
    agents: Literal["region", "zone"] = Field(
        "region", description="decentralized/distributed agents: one per region (boosters sharing "
        "controlled nodes) or one per booster zone")
    solver_tolerance: float = Field(3e-4, gt=0, description="OSQP eps_abs (mg/L); eps_rel = 10x")
    feasibility_every: Seconds = Field(
        10800.0, ge=0, description="spacing of the offline feasible-set boxes; 0 = none")
    feasibility_horizon: Seconds = Field(21600.0, gt=0, description="horizon of the box LPs")
    switching: Switching = Field(default_factory=Switching, description="switching between "
                                 "the controllers of two operational states")
    cooperation: Cooperation = Field(default_factory=Cooperation, description="distributed "
                                     "agents' exchange")
    fault_detection: FaultDetection = Field(default_factory=FaultDetection,
                                            description="how faults become known")
    emergency: Emergency = Field(default_factory=Emergency, description="what a zone's "
                                 "boosters do in emergency")
    governor: Governor = Field(default_factory=Governor, description="no harm against "
                               "constant dosing: per-booster fallback on the run's record")

    def moves_every(self, control_step_s: float) -> int:
        """``move_blocking``, or its default: 2 h of control steps."""
        return int(self.move_blocking or max(1, round(DEFAULT_MOVE_SPAN_S / float(control_step_s))))


class PythonSettings(ControllerSettings):
    """Your own controller: a class with the :class:`dwqc_cli.Controller` protocol, built as
    ``Class(scenario, network, inputs, **settings)`` (or by its ``build`` classmethod with the
    same arguments); a ``Settings`` pydantic model on the class validates ``settings``."""

    label: ClassVar[str] = "your controller"
    type: Literal["python"] = Field("python", description="your own controller class")
    object: str = Field(..., pattern=r"^[^:\s]+:[A-Za-z_][A-Za-z0-9_.]*$",
                        description="the class: 'package.module:Class' (importable) or "
                                    "'file.py:Class' (relative to the scenario file)")
    settings: dict[str, Any] = Field(default_factory=dict, description="keyword settings for "
                                     "the class (checked by its Settings model when it has one)")


BUILTIN_CONTROLLERS = (NoneSettings, ConstantSettings, PISettings, RFMPCSettings,
                       ClairvoyantSettings, PythonSettings)
REGISTERED_SETTINGS: dict[str, type[ControllerSettings]] = {}   # tag -> settings of controller
#   types registered at run time (:func:`dwqc_cli.control.registry.register_controller`)


class _Registered(Strict):
    """The union's member for a registered type: validated by that type's own settings."""

    type: str

    @model_validator(mode="wrap")
    @classmethod
    def _as_registered(cls, data: Any, handler: Any) -> Any:
        if isinstance(data, ControllerSettings):
            return data
        return REGISTERED_SETTINGS[data["type"]].model_validate(data)


def _controller_tag(value: Any) -> str | None:
    """The union's tag of a controller value: its ``type`` (``registered`` for a registered
    type's)."""
    tag = value.get("type") if isinstance(value, dict) else getattr(value, "type", None)
    return "registered" if tag in REGISTERED_SETTINGS else tag


Controller = Annotated[
    Union[tuple(Annotated[c, Tag(c.model_fields["type"].default)] for c in BUILTIN_CONTROLLERS)
          + (SkipJsonSchema[Annotated[_Registered, Tag("registered")]],)],
    Discriminator(_controller_tag),
]


# --------------------------------------------------------------------------- the rest

class Uncertainty(Strict):
    """Plant-side mismatch against the controller's models (relative half-widths, uniform)."""

    demand: float = Field(0.0, ge=0, lt=1, description="each junction's demand x (1 +/- demand)")
    demand_period: Seconds = Field(3600.0, gt=0, description="how often demand noise is redrawn")
    bulk: float = Field(0.0, ge=0, lt=1, description="bulk coefficient x (1 +/- bulk), per pipe")
    wall: float = Field(0.0, ge=0, lt=1, description="wall coefficient x (1 +/- wall), per pipe")
    seed: int = Field(0, description="seed of the random draws")

    @property
    def active(self) -> bool:
        return self.demand > 0 or self.bulk > 0 or self.wall > 0


class Source(Strict):
    node: Id
    type: Literal["CONCEN", "SETPOINT", "FLOWPACED", "MASS"] = Field(
        "CONCEN", description="EPANET source type")
    value: float = Field(..., ge=0, description="source strength, mg/L (MASS: mg/min)")

    _node = field_validator("node", mode="before")(_to_str_id)


class Quality(Strict):
    """Chlorine set-up for networks whose .inp has none (or to override it)."""

    bulk_coeff: float | None = Field(None, le=0, description="first-order bulk, 1/day (negative)")
    wall_coeff: float | None = Field(None, le=0, description="first-order wall, length/day (negative)")
    tank_bulk_coeff: float | None = Field(None, le=0, description="tank bulk, 1/day; default bulk_coeff")
    initial: float | dict[str, float] | None = Field(
        None, description="initial mg/L everywhere, or per node id")
    sources: list[Source] = Field(default_factory=list, description="chlorine sources (e.g. "
                                  "the reservoirs' treated water)")
    tolerance: float | None = Field(None, gt=0, description="EPANET quality tolerance, mg/L")

    @field_validator("initial", mode="before")
    @classmethod
    def _ids(cls, value: Any) -> Any:
        if isinstance(value, dict):
            return {str(_to_str_id(k)): v for k, v in value.items()}
        return value


class HydraulicsSettings(Strict):
    """EPANET's demand model. Demand-driven (DDA, the .inp's usual setting) delivers every
    demand whatever the pressure, so an under-pressured network shows negative pressures;
    pressure-driven (PDA, EPANET 2.2) delivers less where the pressure is below
    ``required_pressure`` and nothing below ``minimum_pressure``. Pressures in the network's
    units (m for SI flow units, psi for US ones)."""

    demand_model: Literal["DDA", "PDA"] = Field(
        "DDA", description="DDA: demand-driven (the .inp's demands, whatever the pressure); PDA: "
        "pressure-driven (demands fall with the pressure; EPANET 2.2)")
    minimum_pressure: float = Field(0.0, ge=0, description="PDA: pressure at and below which "
                                    "a junction delivers nothing (m or psi)")
    required_pressure: float = Field(
        20.0, gt=0, description="PDA: pressure from which a junction delivers its full demand "
        "(m or psi; must exceed minimum_pressure)")
    pressure_exponent: float = Field(0.5, gt=0, description="PDA: exponent of the "
                                     "pressure-demand relation")

    @model_validator(mode="after")
    def _ordered(self) -> "HydraulicsSettings":
        if self.demand_model == "PDA" and self.required_pressure <= self.minimum_pressure:
            raise ValueError(f"required_pressure {self.required_pressure:g} must exceed "
                             f"minimum_pressure {self.minimum_pressure:g}")
        return self


class Identification(Strict):
    """How the controller's models are identified (part of the model cache key, so that
    ``dwqc identify`` and ``dwqc simulate`` of one scenario use the same models)."""

    n_experiments: int = Field(32, ge=2, description="output-estimation experiments per state "
                               "(plus inflow experiments and a validation run)")
    seed: int = Field(0, ge=0, description="seed of the excitation design")
    structure: Literal["kernel", "tracking"] = Field(
        "kernel", description="model structure: the partition's path kernel, or own tracking")
    uncertainty: bool = Field(False, description="run each experiment under its own draw of the "
                              "scenario's uncertainty")
    n_regime_experiments: int = Field(
        0, ge=0, description="extra experiments around each booster's operating level (its "
        "initial value) where the ladder design does not reach it, plus one constant run there "
        "checked in fit.json's regime_fit; 0: none")
    experiment_tolerance_mg_L: float | None = Field(
        None, gt=0, description="EPANET quality tolerance of the estimation experiments where "
        "the plant's is coarser (mg/L, e.g. 0.001; the .inp's default 0.01 merges water "
        "differing by less into one segment, an error a linear model cannot follow): the model "
        "is fitted to the network's transport, and a twin of one experiment at the plant's "
        "tolerance adds the plant's segment-merging error to the output-error bound. Lower "
        "validation max error, but the model then predicts the plant itself slightly less "
        "well (docs/identification.md); null (default): the plant's tolerance, no twin")


class Outputs(Strict):
    dir: str | None = Field(None, description="run directory; default runs/<scenario name>. "
                            "Replaced only when it is a dwqc run directory or empty")

    @field_validator("dir")
    @classmethod
    def _usable_dir(cls, value: str | None) -> str | None:
        if value is not None and (not value.strip() or "\x00" in value):
            raise ValueError("outputs.dir must be a directory path (not empty, no NUL)")
        return value
    csv: bool = Field(False, description="also write timeseries.csv")
    report: bool = Field(True, description="write report.html")
    nodes: Literal["monitored", "all"] = Field(
        "monitored", description="chlorine recorded at monitored nodes and boosters, or at all nodes")


class Scenario(Strict):
    """One closed-loop run: network, time, boosters, monitored nodes, controller, faults."""

    name: str | None = Field(None, description="a plain name (no path separators, no leading "
                             "'.'); default: the scenario file's stem")

    @field_validator("name")
    @classmethod
    def _plain_name(cls, value: str | None) -> str | None:
        if value is not None and (not value or len(value) > 120 or value.startswith(".")
                                  or any(c in "/\\" or ord(c) < 32 for c in value)):
            raise ValueError("name must be a plain name of 1-120 characters: no '/' or '\\', no "
                             "leading '.' (so not '..'), no control characters")
        return value
    description: str = Field("", description="free text shown in the report")
    extends: str | None = Field(None, description="base scenario file, relative to this one")
    network: str = Field(..., description=".inp path, relative to the scenario file")
    time: TimeSettings = Field(default_factory=TimeSettings, description="duration and "
                               "control step")
    band: Band = Field(default_factory=Band, description="default band of monitored nodes, mg/L")
    boosters: list[Booster] = Field(default_factory=list, description="the chlorine boosters "
                                    "the controller sets")
    monitored: list[Monitored] = Field(default_factory=list, description="the nodes whose "
                                       "chlorine is kept in the band")
    evaluation: Evaluation = Field(default_factory=Evaluation, description="the KPI window")
    controller: SerializeAsAny[Controller] = Field(
        default_factory=NoneSettings, description="the controller (type: none, constant, pi, "
        "rfmpc, clairvoyant, python or a registered type)")
    faults: list[Fault] = Field(default_factory=list, description="plant and sensor faults "
                                "with their times")
    uncertainty: Uncertainty = Field(default_factory=Uncertainty, description="plant-side "
                                     "mismatch against the controller's models")
    quality: Quality | None = Field(None, description="chlorine set-up, for networks whose "
                                    ".inp has none")
    hydraulics: HydraulicsSettings = Field(default_factory=lambda: HydraulicsSettings(),
                                           description="EPANET's demand model")
    identification: Identification = Field(default_factory=Identification, description="how "
                                           "the controller's models are identified")
    outputs: Outputs = Field(default_factory=Outputs, description="what the run writes")

    @model_validator(mode="after")
    def _unique(self) -> "Scenario":
        for what, ids in (("booster", [b.node for b in self.boosters]),
                          ("monitored node", [m.node for m in self.monitored]),
                          ("fault", [f.id for f in self.faults])):
            seen: set[str] = set()      # (one pass: list.count made 10,000 faults quadratic)
            dup = sorted({i for i in ids if i in seen or seen.add(i)})
            if dup:
                raise ValueError(f"duplicate {what} id(s): {', '.join(dup)}")
        return self

    def band_of(self, node: str) -> Band:
        for m in self.monitored:
            if m.node == node and m.band is not None:
                return m.band
        return self.band

    @property
    def booster_ids(self) -> list[str]:
        return [b.node for b in self.boosters]

    @property
    def monitored_ids(self) -> list[str]:
        return [m.node for m in self.monitored]
