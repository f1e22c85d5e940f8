"""Settings changed in code instead of YAML: ``{"controller.safety_zone": 0.02}``.

Keys are dotted paths into the scenario (``time.duration``, ``boosters.0.u_max``: integers
index lists); values are what the YAML would hold (``"6h"`` is read as a time). The result is
validated like a file, and a bad key or value is a ScenarioError naming the key and the fix.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Mapping

from pydantic import ValidationError

from dwqc_cli.config.loader import LoadedScenario
from dwqc_cli.config.models import Scenario
from dwqc_cli.config.unions import without_tags
from dwqc_cli.errors import ScenarioError


def set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    """Set ``key`` (dotted path) in the nested ``data`` (dicts and lists) to ``value``; missing
    sections are created. Raises ValueError with the reason when the path does not fit."""
    parts = key.split(".")
    node: Any = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[:depth]) or "the scenario"
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ValueError(f"'{where}' has {len(node)} entries, no index {part}")
            if last:
                node[int(part)] = value
            else:
                if node[int(part)] is None:
                    node[int(part)] = {}
                node = node[int(part)]
            continue
        if not isinstance(node, dict):
            raise ValueError(f"'{where}' is a value, not a section")
        if last:
            node[part] = value
        else:
            if node.get(part) is None:
                node[part] = {}
            node = node[part]


def with_overrides(loaded: LoadedScenario, overrides: Mapping[str, Any]) -> LoadedScenario:
    """``loaded`` with ``overrides`` applied and validated (same file and hashes)."""
    data = loaded.scenario.model_dump(mode="json")
    for key, value in overrides.items():
        try:
            set_dotted(data, str(key), value)
        except ValueError as exc:
            raise ScenarioError(f"override {key}: {exc}", file=str(loaded.path), field=str(key),
                                fix="point the key at a field of the scenario "
                                    "(schemas/scenario.schema.json)") from None
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        # the controller/fault union's tag is not part of the user's key
        loc = ".".join(str(p) for p in without_tags(err["loc"]))
        msg = ("unknown key" if err.get("type") == "extra_forbidden"
               else err["msg"].removeprefix("Value error, "))
        raise ScenarioError(f"overrides make the scenario invalid: {loc}: {msg}",
                            file=str(loaded.path), field=loc or None,
                            fix="check the override keys and values against "
                                "schemas/scenario.schema.json") from None
    return replace(loaded, scenario=scenario)
