"""Your own controller in the loop: ``controller: {type: python, object: "pkg.mod:Class",
settings: {...}}`` in a scenario, or ``dwqc_cli.run(..., controller=obj)``.

The object follows the :class:`dwqc_cli.control.base.Controller` protocol: ``make_step(time_s,
measurements)`` returns one value per booster (scenario order; mg/L, MASS boosters mg/min) or
None to leave the plant's sources. ``drives_boosters``, ``stats`` and ``outputs()`` are
optional. :class:`Guarded` wraps it: values outside a booster's bounds are clipped and a
non-finite or misshapen answer holds the last values, each counted in kpis.json ``solver``.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.control.base import ControllerOutputs
from dwqc_cli.planning.values import initial_values
from dwqc_cli.errors import ScenarioError

FIELD = "controller.object"


def load_object(ref: str) -> Any:
    """The object ``ref`` names: ``package.module:Name`` (importable) or ``/path/file.py:Name``.

    Parameters
    ----------
    ref
        ``MODULE:NAME``; NAME may be dotted (an attribute of an attribute).

    Returns
    -------
    object
        What NAME is in the module.
    """
    mod_ref, _, name = ref.rpartition(":")
    try:
        if mod_ref.endswith(".py"):
            path = Path(mod_ref)
            if not path.is_file():
                raise ScenarioError(f"controller module {path} does not exist", field=FIELD,
                                    fix="give an existing .py file (relative to the scenario) "
                                        "or an importable module")
            key = "dwqc_user_" + hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
            module = sys.modules.get(key)
            if module is None:
                spec = importlib.util.spec_from_file_location(key, path)
                module = importlib.util.module_from_spec(spec)
                sys.modules[key] = module
                spec.loader.exec_module(module)
        else:
            module = importlib.import_module(mod_ref)
        obj = module
        for part in name.split("."):
            obj = getattr(obj, part)
        return obj
    except ScenarioError:
        raise
    except (ImportError, AttributeError) as exc:
        raise ScenarioError(f"controller object '{ref}' cannot be loaded: {exc}", field=FIELD,
                            fix="check the module is importable (PYTHONPATH) and the name "
                                "after ':' exists in it") from None


def _settings(cls: Any, settings: dict) -> dict:
    model = getattr(cls, "Settings", None)
    if model is None or not hasattr(model, "model_validate"):
        return dict(settings)
    from pydantic import ValidationError
    try:
        return dict(model.model_validate(settings).model_dump())
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise ScenarioError(f"controller.settings.{where}: {err['msg']}",
                            field=f"controller.settings.{where}",
                            fix=f"see {cls.__name__}.Settings") from None


def external_needs(c) -> set[str]:
    """The stage outputs the class asks for (its ``needs`` attribute; none by default)."""
    return set(getattr(load_object(c.object), "needs", ()) or ())


def build_external(scenario: Scenario, network, inputs) -> "Guarded":
    """``controller: {type: python}``: the class built as ``Class.build(scenario, network,
    inputs, **settings)`` when it has ``build``, else ``Class(scenario, network, inputs,
    **settings)``, then guarded (:class:`Guarded`)."""
    c = scenario.controller
    cls = load_object(c.object)
    kwargs = _settings(cls, c.settings)
    try:
        make = getattr(cls, "build", cls)
        obj = make(scenario, network, inputs, **kwargs)
    except TypeError as exc:
        raise ScenarioError(f"controller object '{c.object}' cannot be built: {exc}",
                            field="controller.settings",
                            fix="give the settings its constructor takes") from None
    return Guarded.of(obj, scenario, network, label=getattr(cls, "label", cls.__name__))


class Guarded:
    """A controller the loop can trust with any answer: bounds applied, bad answers held.

    Parameters
    ----------
    inner
        The user's controller.
    lo, hi
        Each booster's bounds (scenario order; mg/L, MASS boosters mg/min).
    u0
        The values held before the first good answer.
    """

    def __init__(self, inner: Any, lo: np.ndarray, hi: np.ndarray, u0: np.ndarray,
                 label: str = ""):
        self.inner, self.lo, self.hi = inner, lo, hi
        self.last = np.asarray(u0, dtype=float)
        self.drives_boosters = bool(getattr(inner, "drives_boosters", True))
        self.label = label
        self.stats: dict = {"external_controller": label, "external_clipped_steps": 0,
                            "external_rejected_steps": 0}

    @classmethod
    def of(cls, inner: Any, scenario: Scenario, network, label: str = "") -> "Guarded":
        """``inner`` guarded with ``scenario``'s booster bounds."""
        lo = np.array([b.u_min for b in scenario.boosters], dtype=float)
        hi = np.array([b.u_max for b in scenario.boosters], dtype=float)
        return cls(inner, lo, hi, initial_values(scenario, network),
                   label=label or type(inner).__name__)

    def make_step(self, time_s: float, measurements: Any) -> np.ndarray | None:
        """The inner controller's answer, within the bounds (see the class)."""
        u = self.inner.make_step(time_s, measurements)
        if u is None:
            return None
        try:
            u = np.asarray(u, dtype=float).reshape(self.last.shape)
        except (TypeError, ValueError):
            u = None
        if u is None or not np.all(np.isfinite(u)):
            self.stats["external_rejected_steps"] += 1
            return self.last.copy()
        clipped = np.clip(u, self.lo, self.hi)
        if np.any(clipped != u):
            self.stats["external_clipped_steps"] += 1
        self.last = clipped
        return clipped

    def outputs(self) -> ControllerOutputs:
        """The inner controller's outputs (empty when it has none), its stats in ``solver``."""
        inner = getattr(self.inner, "outputs", None)
        out = inner() if callable(inner) else ControllerOutputs()
        extra = getattr(self.inner, "stats", None)
        if isinstance(extra, dict):
            out.solver.update({k: v for k, v in extra.items() if _plain(v)})
        out.solver.update(self.stats)
        return out


def _plain(v: Any) -> bool:
    return isinstance(v, (str, int, float, bool)) or v is None
