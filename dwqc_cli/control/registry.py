"""Controller types, one registration each: its settings, what it reads, how it is built.

A type's *facts* (display label, whether it is a yardstick, whether it acts on boosters) are
class attributes of its settings model (:class:`dwqc_cli.config.models.ControllerSettings`);
its registration here adds how it is built and which stage outputs it reads. The factory
(:func:`dwqc_cli.control.build_controller`), :func:`dwqc_cli.control.needs`, the pipeline's
yardsticks, error-message tags and batch grids all read this one table, so a new controller
type is one module and one :func:`register_controller` call (``tests/test_registry.py``
adds one from outside the package).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from dwqc_cli.config.models import (BUILTIN_CONTROLLERS, REGISTERED_SETTINGS,
                                    ControllerSettings, Scenario)
from dwqc_cli.errors import ScenarioError

STAGES = frozenset({"partition", "models", "hydraulics", "plan"})


def _nothing(settings) -> set[str]:
    return set()


@dataclass(frozen=True)
class ControllerType:
    """One controller type.

    Parameters
    ----------
    settings
        Its settings model (a :class:`ControllerSettings` with a ``type: Literal[...]`` field
        whose value is the tag a scenario names).
    build
        ``build(scenario, network, inputs) -> Controller``; ``inputs`` is a
        :class:`dwqc_cli.control.ControllerInputs` with the stage outputs :attr:`needs` asked
        for.
    needs
        ``needs(settings) -> set`` of stage outputs it reads, a subset of ``{'partition',
        'models', 'hydraulics', 'plan'}``.
    """

    settings: type[ControllerSettings]
    build: Callable
    needs: Callable = field(default=_nothing)

    @property
    def tag(self) -> str:
        """The ``controller.type`` a scenario names."""
        return str(self.settings.model_fields["type"].default)

    @property
    def label(self) -> str:
        """Display name (reports, tables)."""
        return self.settings.label or self.tag

    @property
    def yardstick(self) -> bool:
        """A baseline itself: its runs get no constant-dosing comparison."""
        return bool(self.settings.yardstick)


CONTROLLERS: dict[str, ControllerType] = {}


def register_controller(settings: type[ControllerSettings], build: Callable,
                        needs: Callable = _nothing) -> ControllerType:
    """Register a controller type, so that scenarios may name it as ``controller.type``.

    Parameters
    ----------
    settings, build, needs
        As :class:`ControllerType`. ``settings`` must derive from
        :class:`dwqc_cli.config.models.ControllerSettings` and have a ``type`` field with a
        default (the tag). Registering a tag again replaces the earlier registration (a
        notebook re-running its cell); a built-in tag cannot be taken by another settings
        model.

    Returns
    -------
    ControllerType
        The registration.
    """
    if not (isinstance(settings, type) and issubclass(settings, ControllerSettings)):
        raise TypeError("settings must be a dwqc_cli.config.models.ControllerSettings subclass")
    spec = ControllerType(settings=settings, build=build, needs=needs)
    tag = spec.tag
    if not tag or tag == "registered":
        raise ValueError("the settings model needs a 'type' field with a default (the tag)")
    builtin = {str(c.model_fields["type"].default): c for c in BUILTIN_CONTROLLERS}
    if tag in builtin and builtin[tag] is not settings:
        raise ValueError(f"controller type '{tag}' is built in; choose another tag")
    if tag not in builtin:
        REGISTERED_SETTINGS[tag] = settings
    CONTROLLERS[tag] = spec
    return spec


def controller_type(scenario: Scenario) -> ControllerType:
    """The registration of ``scenario``'s controller type; a ScenarioError naming the choices
    when nothing is registered under it (a type registered in another process)."""
    tag = scenario.controller.type
    try:
        return CONTROLLERS[tag]
    except KeyError:
        raise ScenarioError(f"controller type '{tag}' is not registered in this process",
                            field="controller.type",
                            fix="use one of " + ", ".join(sorted(CONTROLLERS)) + ", or register "
                                "it (dwqc_cli.register_controller) before the run") from None


def needs(scenario: Scenario) -> set[str]:
    """The stage outputs the scenario's controller reads: a subset of {'partition', 'models',
    'hydraulics', 'plan'} ('hydraulics': the predicted flows of every operational state;
    'plan': the feedforward plan)."""
    got = set(controller_type(scenario).needs(scenario.controller))
    unknown = got - STAGES
    if unknown:
        raise ValueError(f"controller type '{scenario.controller.type}' needs unknown stage "
                         f"output(s) {sorted(unknown)}; choose from {sorted(STAGES)}")
    return got
