"""YAML -> :class:`Scenario`, with ``extends:`` and errors that name file, field, line and fix."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from dwqc_cli.config.limits import nonfinite_problems
from dwqc_cli.config.messages import (bare_time_notes, message_and_fix, partial_data,
                                      unknown_key_fix)
from dwqc_cli.config.models import Scenario
from dwqc_cli.errors import ScenarioError

SCHEMA_LINE = "# yaml-language-server: $schema="


@dataclass(frozen=True)
class LoadedScenario:
    """A validated scenario plus where it came from; ``notes``: one-line warnings (file,
    field, fix) about values read in a way the user may not mean.

    ``scenario.network`` is an absolute path; ``files`` lists the scenario file and every file
    it extends (child first), with their sha256 hashes in ``hashes``."""

    scenario: Scenario
    path: Path
    files: tuple[Path, ...]
    hashes: dict[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()     # warnings that are not errors (a time without a unit)

    @property
    def name(self) -> str:
        return self.scenario.name or _plain_stem(self.path)


MAX_FILE_BYTES = 1 << 20
"""Largest scenario file (and file named by ``extends``) dwqc reads: 1 MiB."""
MAX_EXTENDS_DEPTH = 16
"""Longest ``extends`` chain."""
MAX_NODES = 200_000
"""Most YAML values in one file, counting every alias expansion (a 'billion laughs' document
is refused instead of expanded)."""
YAML_SUFFIXES = (".yaml", ".yml")


def _short(value: Any, n: int = 40) -> str:
    """A user's value as it may appear in a message: repr, cut at ``n`` characters."""
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


def _read_text(path: Path, *, extended_from: Path | None = None) -> str:
    """The UTF-8 text of a scenario file: a regular file of at most :data:`MAX_FILE_BYTES`
    (and, for a file named by ``extends``, a .yaml/.yml one). Its content never appears in an
    error message."""
    where = str(extended_from) if extended_from is not None else str(path)
    field = "extends" if extended_from is not None else None
    if extended_from is not None and path.suffix.lower() not in YAML_SUFFIXES:
        raise ScenarioError(f"'extends: {path}' is not a .yaml/.yml file", file=where, field=field,
                            fix="extend another scenario YAML file")
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ScenarioError(f"file not found: {path}" if field else "file not found", file=where,
                            field=field, fix="check the path (relative to "
                            + ("the scenario file)" if field else "where dwqc runs)")) from None
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}",
                            file=where, field=field, fix="give a readable scenario file") from None
    import stat as _stat
    if not _stat.S_ISREG(st.st_mode):
        raise ScenarioError(f"{path} is not a regular file", file=where, field=field,
                            fix="give a scenario YAML file (not a directory or device)")
    if st.st_size > MAX_FILE_BYTES:
        raise ScenarioError(f"{path} is {st.st_size} bytes, more than the {MAX_FILE_BYTES} a "
                            "scenario file may have", file=where, field=field,
                            fix="give a scenario YAML file (scenarios are a few kB)")
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"cannot read {path}: {exc.strerror or exc}", file=where, field=field,
                            fix="give a readable scenario file") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"{path} has more than {MAX_FILE_BYTES} bytes", file=where,
                            field=field, fix="give a scenario YAML file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError("not UTF-8 text", file=str(path),
                            fix="save the scenario as UTF-8 text") from None


def _check_nodes(root: Any, path: Path) -> None:
    """Refuse duplicate mapping keys (naming both lines) and documents whose aliases expand to
    more than :data:`MAX_NODES` values or refer to themselves."""
    size: dict[int, int] = {}
    busy: set[int] = set()
    stack: list[tuple[Any, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        if done:
            busy.discard(id(node))
            kids = ([k for kv in node.value for k in kv] if isinstance(node, yaml.MappingNode)
                    else node.value)
            size[id(node)] = 1 + sum(size[id(k)] for k in kids)
            if size[id(node)] > MAX_NODES:
                raise ScenarioError(f"the document expands to more than {MAX_NODES} values "
                                    "(aliases)", file=str(path),
                                    fix="write the scenario without repeated '*' aliases")
            continue
        if id(node) in size:
            continue
        if id(node) in busy:
            raise ScenarioError("an alias refers to the node that contains it", file=str(path),
                                field=f"line {node.start_mark.line + 1}",
                                fix="remove the recursive '*' alias")
        if not isinstance(node, (yaml.MappingNode, yaml.SequenceNode)):
            size[id(node)] = 1
            continue
        busy.add(id(node))
        stack.append((node, True))
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, int] = {}
            for k, _ in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value != "<<":
                    key = (k.tag, k.value)
                    line = k.start_mark.line + 1
                    if key in first:
                        raise ScenarioError(
                            f"duplicate key {_short(k.value)} at line {first[key]} and line {line}",
                            file=str(path), field=f"line {line}",
                            fix="keep one of the two (YAML keys must be unique)")
                    first[key] = line
            kids = [k for kv in node.value for k in kv]
        else:
            kids = list(node.value)
        stack.extend((k, False) for k in reversed(kids) if id(k) not in size)


MAX_DEPTH = 64
"""Deepest nesting of ``[``/``{`` and of indentation levels (in 256 columns) dwqc parses; a
deeper document is refused before parsing (PyYAML's scanner is quadratic in the depth)."""


def _too_deep(text: str) -> bool:
    depth = top = 0
    quote = ""
    for ch in text:
        if quote:
            if ch == quote or ch == "\n":
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
            top = max(top, depth)
        elif ch in "]}":
            depth -= 1
    if top > MAX_DEPTH:
        return True
    return any(len(ln) - len(ln.lstrip(" ")) > 4 * MAX_DEPTH for ln in text.splitlines())


class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):
    """libyaml's safe loader where PyYAML was built with it (about 6x faster), else PyYAML's,
    reading ``13:10`` as the text it looks like (a clock time), as YAML 1.2 does. YAML 1.1,
    PyYAML's, reads unquoted colon-separated digits as a base-60 number (``13:10`` -> 790),
    so ``start: 13:10`` would silently be 790 s; as text the clock-time parser reads it as
    13 h 10 min."""


_SEXAGESIMAL = re.compile(r"^[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+(?:\.[0-9_]*)?$")
_Loader.yaml_implicit_resolvers = {
    ch: ([("tag:yaml.org,2002:str", _SEXAGESIMAL)] if ch in "+-0123456789" else []) + list(rs)
    for ch, rs in _Loader.yaml_implicit_resolvers.items()}
_LOADER = _Loader


def yaml_value(text: str) -> Any:
    """One YAML value (a ``--grid`` or ``--set`` item) read as a scenario file is."""
    return yaml.load(text, Loader=_LOADER)


def _compose_and_construct(text: str, path: Path) -> tuple[Any, Any]:
    """One parse: the node tree (checked by :func:`_check_nodes`: duplicate keys, aliases;
    its marks give the line numbers of later errors), then the data built from those nodes."""
    loader = _LOADER(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None, None
        _check_nodes(node, path)
        return node, loader.construct_document(node)
    finally:
        loader.dispose()


def _parse_yaml(text: str, path: Path) -> tuple[dict[str, Any], Any]:
    if path.suffix.lower() == ".inp" or text[:4096].lstrip()[:7].upper() == "[TITLE]":
        raise ScenarioError("is an EPANET network, not a scenario", file=str(path),
                            fix=f"generate a scenario for it: dwqc scenario new --inp {path} "
                            "-k 3 -m 8 --out scenarios/NAME.yaml, then pass that YAML")
    if _too_deep(text):
        raise ScenarioError(f"the YAML is nested more than {MAX_DEPTH} levels deep",
                            file=str(path), fix="write the scenario as ordinary nested mappings")
    try:
        node, data = _compose_and_construct(text, path)
    except ScenarioError:
        raise
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else None
        problem = exc.problem or "cannot parse"
        raise ScenarioError(f"YAML syntax error: {problem}", file=str(path), field=where,
                            fix="correct the YAML at that position (indentation, ':' after keys, quotes)") from None
    except yaml.YAMLError as exc:
        detail = type(exc).__name__
        if isinstance(exc, yaml.reader.ReaderError):
            detail = f"special character at position {exc.position}"
        raise ScenarioError(f"YAML error: {detail}", file=str(path),
                            fix="correct the YAML (plain UTF-8 text, no control characters)") from None
    except (RecursionError, MemoryError):
        raise ScenarioError("the YAML is nested too deeply", file=str(path),
                            fix="write the scenario as ordinary nested mappings") from None
    except (ValueError, TypeError, OverflowError) as exc:   # a value YAML cannot build (e.g. a date)
        raise ScenarioError(f"YAML value cannot be read ({type(exc).__name__})", file=str(path),
                            fix="quote the value") from None
    if data is None:
        raise ScenarioError("the file is empty", file=str(path),
                            fix="a scenario needs at least 'network:'")
    if not isinstance(data, dict):
        raise ScenarioError(f"top level must be a mapping, got {type(data).__name__}", file=str(path),
                            fix="write the scenario as 'key: value' lines")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:
        raise ScenarioError(f"keys must be strings, got {_short(bad[0])}", file=str(path),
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


def _fix_for(err: dict[str, Any]) -> str:
    """The fix of a pydantic error (unknown keys: did-you-mean over the model the key belongs
    to, :func:`dwqc_cli.config.messages.unknown_key_fix`)."""
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        return unknown_key_fix(Scenario, tuple(err.get("loc") or ()))
    if kind == "missing":
        return "add the field"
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


def _clean_loc(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop pydantic's union tags (``faults.0.pipe_break.link`` -> ``faults.0.link``) and its
    validator names."""
    from dwqc_cli.config.unions import without_tags
    return tuple(p for p in without_tags(loc) if not (isinstance(p, str) and "function-" in p))


def _plain_path(value: str, path: Path, field: str) -> Path:
    """``value`` (relative to ``path``'s directory) as an absolute path, or a ScenarioError."""
    if "\x00" in value or not value.strip():
        raise ScenarioError(f"'{field}' is not a usable path", file=str(path), field=field,
                            fix="give a file path")
    try:
        return (path.parent / value).resolve()
    except (OSError, RuntimeError, ValueError):
        raise ScenarioError(f"'{field}' cannot be resolved: {_short(value)}", file=str(path),
                            field=field, fix="give a plain file path") from None


def _raw(path: Path, seen: tuple[Path, ...]) -> tuple[dict[str, Any], list[tuple[Path, Any, str]]]:
    """Merged raw mapping of ``path`` and its ``extends`` chain; docs lists (file, yaml node, text)."""
    try:
        path = path.resolve()
    except (OSError, RuntimeError, ValueError):
        raise ScenarioError("cannot resolve the path", file=str(path),
                            fix="give a plain file path") from None
    if path in seen:
        chain = " -> ".join(p.name for p in (*seen, path))
        raise ScenarioError(f"'extends' forms a cycle: {chain}", file=str(seen[0]), field="extends",
                            fix="remove one of the extends links")
    if len(seen) > MAX_EXTENDS_DEPTH:
        raise ScenarioError(f"'extends' chain longer than {MAX_EXTENDS_DEPTH} files",
                            file=str(seen[0]), field="extends", fix="shorten the chain")
    text = _read_text(path, extended_from=seen[-1] if seen else None)
    data, node = _parse_yaml(text, path)
    if isinstance(data.get("network"), str):
        data["network"] = str(_plain_path(data["network"], path, "network"))
    _own_controller_file(data, path)
    docs = [(path, node, text)]
    parent = data.get("extends")
    if parent is None:
        return data, docs
    if not isinstance(parent, str):
        raise ScenarioError("'extends' must be a file path", file=str(path), field="extends",
                            fix="write extends: other.yaml")
    base, base_docs = _raw(_plain_path(parent, path, "extends"), (*seen, path))
    base.pop("name", None)
    merged = _deep_merge(base, data)
    return merged, docs + base_docs


def _own_controller_file(data: dict, path: Path) -> None:
    """``controller.object: file.py:Class`` resolved against the scenario file's folder."""
    c = data.get("controller")
    ref = c.get("object") if isinstance(c, dict) else None
    if isinstance(ref, str) and ":" in ref and ref.rpartition(":")[0].endswith(".py"):
        mod, _, name = ref.rpartition(":")
        c["object"] = f"{_plain_path(mod, path, 'controller.object')}:{name}"


def _plain_stem(path: Path) -> str:
    """The file's stem as a plain run name (no leading '.', no control characters)."""
    stem = "".join(c if ord(c) >= 32 and c not in "/\\" else "_" for c in path.stem)[:120]
    return stem.lstrip(".") or "scenario"


def load_scenario(path: str | Path) -> LoadedScenario:
    """Read, merge (``extends``) and validate a scenario file. Raises :class:`ScenarioError`
    carrying every schema problem at once (``.problems``), the first in its message."""
    path = Path(path)
    data, docs = _raw(path, ())
    data = dict(data)
    data.pop("extends", None)
    try:
        scenario = Scenario.model_validate(data)
    except (TypeError, OverflowError, ArithmeticError, RecursionError) as exc:
        raise ScenarioError(f"a value cannot be read ({type(exc).__name__})", file=str(path),
                            fix="check the values against schemas/scenario.schema.json") from None
    except ValidationError as exc:
        err = ScenarioError.of(_problems(exc, docs))
        # what validated, so the network checks can still report the rest at once
        err.partial = _partial(data, [tuple(e["loc"]) for e in exc.errors()], path)
        raise err from None
    bad = nonfinite_problems(scenario, str(path))     # NaN / 1e309 / .inf (config/limits.py)
    if bad:
        raise ScenarioError(bad[0], problems=bad)
    return _loaded(scenario, path, docs, data)


def _loaded(scenario: Scenario, path: Path, docs, data: dict[str, Any]) -> LoadedScenario:
    name = scenario.name or _plain_stem(path)
    scenario = scenario.model_copy(update={"name": name})
    hashes = {str(f): hashlib.sha256(t.encode()).hexdigest() for f, _, t in docs}
    notes = () if path.name.endswith(".resolved.yaml") else tuple(
        bare_time_notes(data, Scenario, str(path)))
    return LoadedScenario(scenario=scenario, path=path.resolve(),
                          files=tuple(f for f, _, _ in docs), hashes=hashes, notes=notes)


def _problems(exc: ValidationError, docs) -> list[str]:
    """One line per pydantic error: file, field (with its line), message and fix."""
    problems = []
    for err in exc.errors():
        raw = tuple(err["loc"])
        loc = _clean_loc(raw)
        line = None
        where_file = docs[0][0]
        for f, node, _ in docs:
            line = _line_of(node, loc)
            if line is not None:
                where_file = f
                break
        field = _format_loc(loc) + (f" (line {line})" if line else "")
        text = err["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
        msg = text if len(text) <= 300 else text[:297] + "..."
        fix = _fix_for(err)
        if err.get("type") == "extra_forbidden":
            msg = f"unknown key {_short(loc[-1] if loc else '')}"
        worded = message_and_fix(err, loc)
        if worded is not None:
            msg, fix = worded
        problems.append(ScenarioError(msg, file=str(where_file), field=field, fix=fix).one_line())
    return problems


def _partial(data: dict[str, Any], locs: list[tuple[Any, ...]], path: Path
             ) -> LoadedScenario | None:
    """The scenario without the parts that failed validation (None when that is not valid
    either, or the network itself failed)."""
    rest = partial_data(data, locs)
    if rest is None:
        return None
    try:
        scenario = Scenario.model_validate(rest)
    except (ValidationError, TypeError, OverflowError, ArithmeticError, RecursionError):
        return None
    return _loaded(scenario, path, [], rest)


def dump_scenario(scenario: Scenario) -> str:
    """YAML text of a scenario with every default filled in (``scenario.resolved.yaml``)."""
    data = scenario.model_dump(mode="json", exclude={"extends"})
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
