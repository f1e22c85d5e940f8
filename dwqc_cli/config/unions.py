"""The scenario's tagged unions (controller types, fault types), their tags derived from the
models, in one place: error messages, overrides and batch grids strip the tags pydantic puts
into an error's location with :func:`without_tags`."""

from __future__ import annotations

from typing import Any, get_args

from dwqc_cli.config.models import BUILTIN_CONTROLLERS, REGISTERED_SETTINGS, Fault


def _literal(cls) -> str:
    return str(get_args(cls.model_fields["type"].annotation)[0])


def controller_tags() -> tuple[str, ...]:
    """Every controller ``type`` a scenario may name: the built-in ones, then those registered
    at run time (:func:`dwqc_cli.control.registry.register_controller`)."""
    return tuple(_literal(c) for c in BUILTIN_CONTROLLERS) + tuple(REGISTERED_SETTINGS)


def fault_tags() -> tuple[str, ...]:
    """Every fault ``type`` a scenario may name."""
    return tuple(_literal(c) for c in get_args(get_args(Fault)[0]))


def union_tags() -> frozenset[str]:
    """The tags pydantic may put into an error location: controller and fault types, and
    ``registered`` (the union's member for registered controller types)."""
    return frozenset(controller_tags() + fault_tags() + ("registered",))


def without_tags(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """An error location as the user wrote it: pydantic's union tags dropped where they follow
    ``controller`` or a list index (``faults.0.pipe_break.link`` -> ``faults.0.link``).

    Parameters
    ----------
    loc
        A pydantic error's ``loc``.

    Returns
    -------
    tuple
        The location without the tags.
    """
    tags = union_tags()
    keep: list[Any] = []
    for part in loc:
        if isinstance(part, str) and keep and part in tags and (
                keep[-1] == "controller" or isinstance(keep[-1], int)):
            continue
        keep.append(part)
    return tuple(keep)
