"""YAML -> :class:`Scenario`, with ``extends:`` and errors that name file, field, line and fix."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from dwqc_cli.config.models import Scenario
from dwqc_cli.errors import ScenarioError

SCHEMA_LINE = "# yaml-language-server: $schema="


@dataclass(frozen=True)
class LoadedScenario:
    """A validated scenario plus where it came from.

    ``scenario.network`` is an absolute path; ``files`` lists the scenario file and every file
    it extends (child first), with their sha256 hashes in ``hashes``."""

    scenario: Scenario
    path: Path
    files: tuple[Path, ...]
    hashes: dict[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.scenario.name or self.path.stem


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("file not found", file=str(path),
                            fix="check the path (relative to where dwqc runs)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read: {exc}", file=str(path),
                            fix="save the scenario as UTF-8 text") from None


def _parse_yaml(text: str, path: Path) -> tuple[dict[str, Any], Any]:
    try:
        data = yaml.safe_load(text)
        node = yaml.compose(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else None
        problem = exc.problem or str(exc)
        raise ScenarioError(f"YAML syntax error: {problem}", file=str(path), field=where,
                            fix="correct the YAML at that position (indentation, ':' after keys, quotes)") from None
    except yaml.YAMLError as exc:
        raise ScenarioError(f"YAML error: {exc}", file=str(path), fix="correct the YAML") from None
    if data is None:
        raise ScenarioError("the file is empty", file=str(path),
                            fix="a scenario needs at least 'network:'")
    if not isinstance(data, dict):
        raise ScenarioError(f"top level must be a mapping, got {type(data).__name__}", file=str(path),
                            fix="write the scenario as 'key: value' lines")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:
        raise ScenarioError(f"keys must be strings, got {bad[0]!r}", file=str(path),
                            fix="quote the key")
    return data, node


def _line_of(node: Any, loc: tuple[Any, ...]) -> int | None:
    """1-based line of the YAML node at pydantic location ``loc`` (deepest one found)."""
    line = None
    for key in loc:
        if isinstance(node, yaml.MappingNode):
            nxt = None
            for k, v in node.value:
                if getattr(k, "value", None) == str(key):
                    nxt = v
                    line = k.start_mark.line + 1
                    break
            if nxt is None:
                return line
            node = nxt
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int):
            if key >= len(node.value):
                return line
            node = node.value[key]
            line = node.start_mark.line + 1
        else:
            return line
    return line


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Mappings merge key by key, anything else is replaced. A mapping that names a different
    ``type`` (e.g. ``controller: {type: none}`` over an rfmpc controller) replaces the base:
    the other type's settings would not apply to it."""
    out = dict(base)
    for k, v in over.items():
        if (isinstance(v, dict) and isinstance(out.get(k), dict)
                and ("type" not in v or v.get("type") == out[k].get("type"))):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _field_names() -> set[str]:
    import typing

    from pydantic import BaseModel
    names: set[str] = set()
    todo: list[Any] = [Scenario]
    seen: set[Any] = set()
    while todo:
        tp = todo.pop()
        if tp in seen:
            continue
        seen.add(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            for name, f in tp.model_fields.items():
                names.add(name)
                todo.append(f.annotation)
        for arg in typing.get_args(tp):
            todo.append(arg)
    return names


def _fix_for(err: dict[str, Any]) -> str:
    import difflib
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        key = str(err["loc"][-1]) if err.get("loc") else ""
        close = difflib.get_close_matches(key, sorted(_field_names()), n=1)
        if close:
            return f"did you mean '{close[0]}'?"
        return "remove the key or check its spelling (see schemas/scenario.schema.json)"
    if kind == "missing":
        return "add the field"
    if kind == "union_tag_invalid":
        return "use one of the listed types"
    if kind.endswith("_type") or kind.endswith("_parsing"):
        return "give a value of the expected type"
    return "correct the value"


def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<top>"


_TAGS = {"pipe_break", "pipe_leak", "valve_fault", "pump_failure", "booster_failure",
         "sensor_fault", "none", "constant", "pi", "rfmpc"}


def _clean_loc(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop pydantic's union tags (``faults.0.pipe_break.link`` -> ``faults.0.link``)."""
    keep: list[Any] = []
    for part in loc:
        if isinstance(part, str) and keep and (
                (part in _TAGS and (keep[-1] == "controller" or isinstance(keep[-1], int)))
                or "function-" in part):
            continue
        keep.append(part)
    return tuple(keep)


def _raw(path: Path, seen: tuple[Path, ...]) -> tuple[dict[str, Any], list[tuple[Path, Any, str]]]:
    """Merged raw mapping of ``path`` and its ``extends`` chain; docs lists (file, yaml node, text)."""
    path = path.resolve()
    if path in seen:
        chain = " -> ".join(p.name for p in (*seen, path))
        raise ScenarioError(f"'extends' forms a cycle: {chain}", file=str(seen[0]), field="extends",
                            fix="remove one of the extends links")
    text = _read_text(path)
    data, node = _parse_yaml(text, path)
    if isinstance(data.get("network"), str):
        data["network"] = str((path.parent / data["network"]).resolve())
    docs = [(path, node, text)]
    parent = data.get("extends")
    if parent is None:
        return data, docs
    if not isinstance(parent, str):
        raise ScenarioError("'extends' must be a file path", file=str(path), field="extends",
                            fix="write extends: other.yaml")
    base, base_docs = _raw(path.parent / parent, (*seen, path))
    base.pop("name", None)
    merged = _deep_merge(base, data)
    return merged, docs + base_docs


def load_scenario(path: str | Path) -> LoadedScenario:
    """Read, merge (``extends``) and validate a scenario file. Raises :class:`ScenarioError`
    carrying every schema problem at once (``.problems``), the first in its message."""
    path = Path(path)
    data, docs = _raw(path, ())
    data = dict(data)
    data.pop("extends", None)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            loc = _clean_loc(tuple(err["loc"]))
            line = None
            where_file = docs[0][0]
            for f, node, _ in docs:
                line = _line_of(node, loc)
                if line is not None:
                    where_file = f
                    break
            field = _format_loc(loc) + (f" (line {line})" if line else "")
            msg = err["msg"]
            if err.get("type") == "extra_forbidden":
                msg = f"unknown key '{loc[-1] if loc else ''}'"
            problems.append(ScenarioError(msg, file=str(where_file), field=field,
                                          fix=_fix_for(err)).one_line())
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise ScenarioError(problems[0] + more, problems=problems) from None
    name = scenario.name or path.stem
    scenario = scenario.model_copy(update={"name": name})
    hashes = {str(f): hashlib.sha256(t.encode()).hexdigest() for f, _, t in docs}
    return LoadedScenario(scenario=scenario, path=path.resolve(),
                          files=tuple(f for f, _, _ in docs), hashes=hashes)


def dump_scenario(scenario: Scenario) -> str:
    """YAML text of a scenario with every default filled in (``scenario.resolved.yaml``)."""
    data = scenario.model_dump(mode="json", exclude={"extends"})
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
