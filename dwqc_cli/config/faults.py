"""Fault models of a scenario (``faults:``): plant faults and sensor faults.

Each fault has ``id``, ``type``, ``start`` and an optional ``end`` (the repair); it is active
for start <= t < end. Times in seconds (strings like '10:00' accepted on input).
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import Field, field_validator, model_validator

from dwqc_cli.config.base import Id, Strict, _to_str_id
from dwqc_cli.config.units import Seconds, clock_text


class _Fault(Strict):
    id: Id
    start: Seconds
    end: Seconds | None = Field(None, description="repair time; none = until the end")

    @model_validator(mode="after")
    def _times(self) -> "_Fault":
        if self.end is not None and self.end <= self.start:
            raise ValueError(f"fault {self.id}: end {clock_text(self.end)} must be after start "
                             f"{clock_text(self.start)}; give the repair time after the start, "
                             "or omit end for a fault that lasts to the end")
        return self


class BreakOutflow(Strict):
    """Water lost at a break, modelled as an emitter at one end node of the broken pipe."""

    node: Id | None = Field(None, description="default: the pipe's start node")
    coefficient: float = Field(..., gt=0, description="emitter coefficient, flow units / pressure^0.5")

    _node = field_validator("node", mode="before")(_to_str_id)


class PipeBreak(_Fault):
    type: Literal["pipe_break"] = Field(description="a pipe closed by a break")
    link: Id = Field(description="the broken pipe's id")
    outflow: BreakOutflow | None = Field(None, description="water lost at the break; default "
                                         "none (the pipe is only closed)")

    _link = field_validator("link", mode="before")(_to_str_id)


class PipeLeak(_Fault):
    type: Literal["pipe_leak"] = Field(description="a leak at one end of a pipe (an emitter)")
    link: Id = Field(description="the leaking pipe's id")
    node: Id | None = Field(None, description="emitter node; default the pipe's end node")
    coefficient: float = Field(..., gt=0, description="emitter coefficient, flow units / pressure^0.5")

    _ids = field_validator("link", "node", mode="before")(_to_str_id)


class ValveFault(_Fault):
    """A valve stuck open/closed or at a setting. On a pipe it is the pipe's isolation valve:
    ``status`` closes/opens the pipe, ``setting`` is the minor-loss coefficient of a valve stuck
    part-way."""

    type: Literal["valve_fault"] = Field(description="a valve stuck open, closed or part-way")
    link: Id = Field(description="the valve's (or pipe's) id")
    status: Literal["open", "closed"] | None = Field(None, description="stuck open or closed "
                                                     "(give this or setting)")
    setting: float | None = Field(None, ge=0, description="stuck at this setting (a pipe: "
                                  "minor-loss coefficient; give this or status)")

    _link = field_validator("link", mode="before")(_to_str_id)

    @model_validator(mode="after")
    def _one(self) -> "ValveFault":
        if (self.status is None) == (self.setting is None):
            raise ValueError(f"valve fault {self.id}: give exactly one of 'status' or 'setting'")
        return self


class PumpFailure(_Fault):
    type: Literal["pump_failure"] = Field(description="a pump that stops")
    link: Id = Field(description="the pump's id")

    _link = field_validator("link", mode="before")(_to_str_id)


class BoosterFailure(_Fault):
    """A booster that stops injecting (``off``) or is stuck (at ``value``, else its last value)."""

    type: Literal["booster_failure"] = Field(description="a booster that fails")
    node: Id = Field(description="the booster's node id")
    mode: Literal["off", "stuck"] = Field("off", description="off: injects nothing; stuck: "
                                          "held at value (else its last value)")
    value: float | None = Field(None, ge=0, description="mode stuck: the value it is stuck "
                                "at (mg/L; mg/min for MASS)")

    _node = field_validator("node", mode="before")(_to_str_id)

    @model_validator(mode="after")
    def _value_for_stuck(self) -> "BoosterFailure":
        if self.mode == "off" and self.value is not None:
            raise ValueError(f"booster failure {self.id}: 'value' is for mode 'stuck' (mode "
                             "'off' injects nothing): write mode: stuck, or remove value")
        return self


class SensorFault(_Fault):
    """Corrupts measurements only, never the plant.

    bias: + magnitude; drift: + magnitude per hour since start; stuck: held at ``value`` (else
    the last good reading); dropout: NaN; noise: + N(0, magnitude^2) (seeded)."""

    type: Literal["sensor_fault"] = Field(description="a measurement fault (the plant is "
                                          "unchanged)")
    node: Id | None = Field(None, description="the sensor's node (chlorine, pressure)")
    link: Id | None = Field(None, description="the sensor's link (flow)")
    variable: Literal["chlorine", "pressure", "flow"] = Field(
        "chlorine", description="what the sensor measures")
    kind: Literal["bias", "drift", "stuck", "dropout", "noise"] = Field(
        description="bias: + magnitude; drift: + magnitude per hour since start; stuck: held "
        "at value (else the last good reading); dropout: no reading (NaN); noise: + "
        "N(0, magnitude^2)")
    magnitude: float | None = Field(None, description="bias, drift and noise: the size of "
                                    "the error (mg/L for chlorine; per hour for drift; the "
                                    "noise's standard deviation)")
    value: float | None = Field(None, description="stuck only: the reading it is stuck at; "
                                "default the last good reading")
    seed: int = Field(0, description="noise: seed of the random draws")

    _ids = field_validator("node", "link", mode="before")(_to_str_id)

    @model_validator(mode="after")
    def _target(self) -> "SensorFault":
        self._fields_of_kind()
        if self.variable == "flow":
            if self.link is None:
                raise ValueError(f"sensor fault {self.id}: a flow sensor needs 'link'")
        elif self.node is None:
            raise ValueError(f"sensor fault {self.id}: a {self.variable} sensor needs 'node'")
        return self

    def _fields_of_kind(self) -> None:
        """A field the kind does not read is refused (it would be silently ignored), naming the
        field the kind does read; a bias, drift or noise of 0 changes nothing and is refused."""
        where = f"sensor fault {self.id} (kind {self.kind})"
        if self.kind in ("bias", "drift", "noise"):
            unit = "mg/L per hour" if self.kind == "drift" else "mg/L"
            if self.value is not None:
                raise ValueError(f"{where} takes 'magnitude' ({unit}), not 'value' (which is for "
                                 f"kind 'stuck'): write magnitude: {self.value:g}")
            if self.magnitude is None:
                raise ValueError(f"{where} needs 'magnitude' ({unit})")
            if self.magnitude == 0 or (self.kind == "noise" and self.magnitude < 0):
                raise ValueError(f"{where}: magnitude {self.magnitude:g} changes nothing; give "
                                 "the size of the error" + (" (> 0)" if self.kind == "noise"
                                                            else ""))
        elif self.magnitude is not None:
            takes = ("'value' (the reading it is stuck at) or nothing (the last good reading)"
                     if self.kind == "stuck" else "neither 'magnitude' nor 'value'")
            raise ValueError(f"{where} takes {takes}, not 'magnitude'")
        elif self.kind == "dropout" and self.value is not None:
            raise ValueError(f"{where} takes neither 'magnitude' nor 'value' (the reading is "
                             "missing)")


Fault = Annotated[
    Union[PipeBreak, PipeLeak, ValveFault, PumpFailure, BoosterFailure, SensorFault],
    Field(discriminator="type"),
]

PLANT_FAULTS = ("pipe_break", "pipe_leak", "valve_fault", "pump_failure")
