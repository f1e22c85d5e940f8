"""The JSON Schema of scenario files, for editors (``schemas/scenario.schema.json``).

Generated from the pydantic models, then widened to what the loader accepts on input:

- ids the models coerce from numbers (``node: 2``, ``link: 17``) validate as integers, numbers
  or strings (a field whose before-validator is the models' id coercion);
- the shorthands of models with a before-validator: ``band: [0.25, 0.35]``, ``boosters: [2, 5]``
  and ``monitored: [9, "12"]`` (see :data:`SHORTHANDS`);
- a file with ``extends:`` is an overlay: a mapping merges into its base key by key, so nothing
  inside a mapping is required there (``network`` included, and a ``controller`` mapping may
  omit its ``type``); list items (boosters, faults, ...) replace the base's list and must be
  complete.

Unknown keys stay errors (``additionalProperties: false``), so a typo shows red in the editor.
Cross-field rules (low < high, u_min <= initial <= u_max, unique ids) are the loader's and the
network check's; a schema cannot state them.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from dwqc_cli.config import models
from dwqc_cli.config.base import _to_str_id
from dwqc_cli.config.models import Scenario

SCHEMA_PATH = Path(__file__).resolve().parents[2] / "schemas" / "scenario.schema.json"
DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ID = "https://github.com/dwqc/dwqc/schemas/scenario.schema.json"

ID_INPUT = {"anyOf": [{"type": "string", "minLength": 1}, {"type": "integer"},
                      {"type": "number"}],
            "description": "an .inp node or link id (YAML numbers are read as the id's text)"}

# model name -> extra input forms its before-validator accepts (besides the mapping)
SHORTHANDS: dict[str, list[dict[str, Any]]] = {
    "Band": [{"type": "array", "prefixItems": [{"type": "number", "minimum": 0}] * 2,
              "minItems": 2, "maxItems": 2, "items": False,
              "description": "[low, high] in mg/L"}],
    "Booster": [{"type": ["string", "integer"], "minLength": 1,
                 "description": "the booster's node id; every other field at its default"}],
    "Monitored": [{"type": ["string", "integer"], "minLength": 1,
                   "description": "the monitored node's id; the scenario's band"}],
}


def _pydantic_models() -> dict[str, type]:
    from pydantic import BaseModel
    from dwqc_cli.config import base, faults
    own = {models.__name__, faults.__name__, base.__name__}
    return {name: obj for name, obj in vars(models).items()
            if isinstance(obj, type) and issubclass(obj, BaseModel) and obj.__module__ in own}


def id_fields(model: type) -> set[str]:
    """Fields of ``model`` whose before-validator is the id coercion (numbers -> text)."""
    out: set[str] = set()
    for dec in model.__pydantic_decorators__.field_validators.values():
        if dec.info.mode == "before" and getattr(dec.func, "__func__", dec.func) is _to_str_id:
            out.update(dec.info.fields)
    return out


def shorthand_models() -> set[str]:
    """Models with a model-level before-validator (each must be listed in SHORTHANDS)."""
    return {name for name, m in _pydantic_models().items()
            if any(d.info.mode == "before"
                   for d in m.__pydantic_decorators__.model_validators.values())}


LOOSE_TIME = r"^\s*([0-9]+:"   # how the models' time pattern starts


def _ci(word: str) -> str:
    return "".join(f"[{c.lower()}{c.upper()}]" if c.isalpha() else c for c in word)


def time_pattern() -> str:
    """The loader's time strings as one regular expression (ECMA and Python alike): h:mm,
    h:mm:ss(.s), or a number with an optional unit from the loader's unit table, any case."""
    from dwqc_cli.config.units import _UNITS
    units = "|".join(_ci(u) for u in sorted(_UNITS, key=lambda u: (-len(u), u)))
    return (r"^\s*([0-9]+:[0-5]?[0-9](:[0-5]?[0-9](\.[0-9]+)?)?"
            r"|[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?\s*(" + units + r")?)\s*$")


def _exact_times(node: Any, pattern: str) -> None:
    """Replace the time strings' loose pattern (any letters as a unit) by the exact one."""
    if isinstance(node, dict):
        if node.get("type") == "string" and str(node.get("pattern", "")).startswith(LOOSE_TIME):
            node["pattern"] = pattern
        for v in node.values():
            _exact_times(v, pattern)
    elif isinstance(node, list):
        for v in node:
            _exact_times(v, pattern)


def _widen_id(prop: dict[str, Any]) -> dict[str, Any]:
    keep = {k: v for k, v in prop.items() if k in ("title", "default", "description")}
    if "anyOf" in prop:  # Id | None
        branches = [b for b in prop["anyOf"] if b.get("type") != "string"]
        return {**keep, "anyOf": [copy.deepcopy(ID_INPUT)] + branches}
    return {**keep, **{k: v for k, v in ID_INPUT.items() if k != "description"}}


def _strict_defs(schema: dict[str, Any]) -> None:
    defs = schema["$defs"]
    for name, model in _pydantic_models().items():
        d = defs.get(name)
        if d is None:
            continue
        for f in id_fields(model):
            if f in d.get("properties", {}):
                d["properties"][f] = _widen_id(d["properties"][f])
        if name in SHORTHANDS:
            obj = {k: d.pop(k) for k in list(d) if k not in ("title", "description")}
            d["anyOf"] = [obj, *copy.deepcopy(SHORTHANDS[name])]


def _overlay(node: Any, defs: dict[str, Any], out_defs: dict[str, Any]) -> Any:
    """A copy of ``node`` where objects reachable through mappings require nothing (refs go to
    ``Overlay<Name>`` copies); array items keep the strict definitions."""
    if isinstance(node, list):
        return [_overlay(x, defs, out_defs) for x in node]
    if not isinstance(node, dict):
        return node
    out: dict[str, Any] = {}
    for k, v in node.items():
        if k == "$ref":
            name = v.rsplit("/", 1)[1]
            over = "Overlay" + name
            if over not in out_defs:
                out_defs[over] = {}
                out_defs[over] = _overlay(defs[name], defs, out_defs)
            out[k] = f"#/$defs/{over}"
        elif k == "required":
            continue
        elif k in ("items", "prefixItems", "additionalProperties") and v is not False:
            out[k] = v                     # lists replace: their items stay complete
        elif k == "discriminator":
            continue                       # a mapping may omit its type: no tag to read
        elif k == "oneOf":
            out["anyOf"] = _overlay(v, defs, out_defs)
        else:
            out[k] = _overlay(v, defs, out_defs)
    return out


def scenario_json_schema() -> dict[str, Any]:
    """The scenario JSON Schema (Draft 2020-12): a file with ``extends`` validates as an overlay
    of its base, any other file as a complete scenario."""
    base = copy.deepcopy(Scenario.model_json_schema())   # pydantic may share its dicts
    defs = base.pop("$defs")
    root = base
    root_name = "Scenario"
    defs[root_name] = root
    schema: dict[str, Any] = {"$defs": defs}
    _strict_defs(schema)
    _exact_times(defs, time_pattern())
    overlay_defs: dict[str, Any] = {}
    _overlay({"$ref": f"#/$defs/{root_name}"}, defs, overlay_defs)
    overlay_root = overlay_defs["Overlay" + root_name]
    overlay_root["required"] = ["extends"]
    overlay_root["description"] = ("A scenario that extends another: mappings merge into the "
                                   "base's, lists replace them.")
    defs.update(overlay_defs)
    return {
        "$schema": DRAFT,
        "$id": SCHEMA_ID,
        "title": "dwqc scenario",
        "description": root.get("description", ""),
        "$defs": dict(sorted(defs.items())),
        "if": {"type": "object", "required": ["extends"]},
        "then": {"$ref": "#/$defs/OverlayScenario"},
        "else": {"$ref": "#/$defs/Scenario"},
    }


def schema_text() -> str:
    return json.dumps(scenario_json_schema(), indent=2, sort_keys=True) + "\n"


def write_schema(path: str | Path = SCHEMA_PATH) -> Path:
    """Write the scenario JSON Schema (generated from the pydantic models), atomically."""
    from dwqc_cli.io.atomic import atomic_write_text
    return atomic_write_text(path, schema_text())
