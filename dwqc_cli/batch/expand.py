"""Scenarios x grid x Monte-Carlo samples -> a list of :class:`RunSpec` (no EPANET here).

Grid: ``--grid key=v1,v2`` with ``key`` a dotted path into the scenario (``time.duration``,
``controller.safety_zone``, ``boosters.0.u_max``; integers index lists). Each value is read as
YAML (``0.02`` is a number, ``6h`` a string the time parser reads, ``true`` a boolean). The grid
is the Cartesian product of its axes.

Monte-Carlo: ``--monte-carlo N --seed S`` draws N realisations of the scenario's ``uncertainty``
section. Sample ``i`` sets ``uncertainty.seed`` to ``SeedSequence([S, i])``'s first word, the
same for every scenario and grid point (common random numbers, so runs compare on the same
demand and decay realisations). A scenario whose uncertainty is all zero gets the defaults
:data:`MC_DEFAULTS` (demand ±10 %, bulk ±20 %, wall ±20 %, relative, uniform). Order of
application: scenario file -> Monte-Carlo defaults -> grid values -> sample seed.

Each run's ``input_hash`` is the sha256 of the resolved scenario (network given by content hash,
not path; ``outputs.dir`` dropped) and the dwqc version: equal hashes mean equal inputs, so a
re-run of a batch skips runs whose results with that hash are complete.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml
from pydantic import ValidationError

from dwqc_cli._version import __version__
from dwqc_cli.config import LoadedScenario, Scenario, load_scenario
from dwqc_cli.config.loader import yaml_value
from dwqc_cli.config.overrides import set_dotted
from dwqc_cli.config.unions import without_tags
from dwqc_cli.errors import DwqcError, ScenarioError

MC_DEFAULTS: dict[str, float] = {"demand": 0.1, "bulk": 0.2, "wall": 0.2}
_SAFE = re.compile(r"[^A-Za-z0-9._=+-]+")


class BatchError(DwqcError):
    """A batch cannot be planned or run (bad --grid, unreachable scheduler, ...)."""


@dataclass(frozen=True)
class GridAxis:
    """One ``--grid key=v1,v2,...`` option: a dotted scenario path and its values."""

    key: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch: everything a worker needs (picklable; paths absolute)."""

    run_id: str
    scenario_name: str
    scenario_file: str
    params: dict[str, Any]
    mc_index: int | None
    seed: int | None
    input_hash: str
    scenario: dict[str, Any] = field(repr=False)
    files: tuple[str, ...] = field(default=(), repr=False)
    hashes: dict[str, str] = field(default_factory=dict, repr=False)

    def loaded(self) -> LoadedScenario:
        """The run's scenario, validated, as :func:`dwqc_cli.api.simulate` takes it."""
        return LoadedScenario(scenario=Scenario.model_validate(self.scenario),
                              path=Path(self.scenario_file),
                              files=tuple(Path(f) for f in self.files), hashes=dict(self.hashes))


def parse_grid(items: Sequence[str]) -> list[GridAxis]:
    """Parse ``key=v1,v2`` strings; one-line errors name the option and the fix."""
    axes: list[GridAxis] = []
    for item in items:
        key, sep, rest = item.partition("=")
        key = key.strip()
        if not sep or not key or not rest.strip():
            raise BatchError(f"--grid '{item}': expected key=v1,v2,...",
                             fix="e.g. --grid controller.safety_zone=0.02,0.03")
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.([A-Za-z_][A-Za-z0-9_]*|\d+))*", key):
            raise BatchError(f"--grid '{item}': '{key}' is not a dotted scenario path",
                             fix="use names and list indices joined by dots, e.g. boosters.0.u_max")
        if any(a.key == key for a in axes):
            raise BatchError(f"--grid '{key}' given twice", fix="list all its values in one option")
        texts = tuple(t.strip() for t in rest.split(","))
        if any(not t for t in texts):
            raise BatchError(f"--grid '{item}': empty value", fix="remove the stray comma")
        values = []
        for t in texts:
            try:
                values.append(yaml_value(t))
            except (yaml.YAMLError, ValueError, TypeError, OverflowError):   # e.g. 2020-02-30
                values.append(t)      # the text: the scenario's validation names it
        axes.append(GridAxis(key=key, values=tuple(values), texts=texts))
    return axes


def mc_seed(seed: int, index: int) -> int:
    """The uncertainty seed of Monte-Carlo sample ``index`` of a batch seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def _set_dotted(data: dict[str, Any], key: str, value: Any, where: str) -> None:
    try:
        set_dotted(data, key, value)
    except ValueError as exc:
        raise BatchError(f"--grid {key}: {exc}", file=where,
                         fix="point the key at a field of the scenario (list indices are 0-based)") from None


def _validate(data: dict[str, Any], where: str, what: str) -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in without_tags(err["loc"]))
        msg = "unknown key" if err.get("type") == "extra_forbidden" else err["msg"]
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise ScenarioError(f"{what} makes the scenario invalid: {loc}: {msg}{more}", file=where,
                            fix="check the --grid key and value against "
                                "schemas/scenario.schema.json") from None


def _check_network(sc: Scenario, net, where: str, what: str) -> None:
    """The scenario's problems against its network (:func:`check_scenario`), raised as one
    :class:`ScenarioError` naming the first (and the grid point that made it, if any)."""
    from dwqc_cli.config.checks import check_scenario
    problems = check_scenario(sc, net, where)
    if problems:
        raise ScenarioError.of(problems, f"{what} makes the scenario invalid: " if what else "")


def input_hash(scenario: Scenario, network_sha256: str) -> str:
    """sha256 over the resolved scenario (network by content), dropping ``outputs.dir``."""
    data = scenario.model_dump(mode="json", exclude={"extends"})
    data["network"] = {"sha256": network_sha256}
    data.get("outputs", {}).pop("dir", None)
    blob = json.dumps({"scenario": data, "dwqc": __version__}, sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _fmt_value(text: str) -> str:
    return _SAFE.sub("_", text)[:40]


def expand(files: Sequence[str | Path], grid: Sequence[GridAxis] = (), *,
           monte_carlo: int | None = None, seed: int = 0) -> list[RunSpec]:
    """Every run of the batch, in order scenario -> grid point -> sample. Raises
    :class:`ScenarioError`/:class:`BatchError` before anything runs when a scenario or a grid
    value is invalid, against its network too (the checks of ``dwqc validate``: an unknown
    node or link, a fault that cannot compose); a run that fails while it runs is recorded."""
    from dwqc_cli.plant import file_sha256

    if not files:
        raise BatchError("no scenario files given", fix="pass one or more scenario YAML files")
    if monte_carlo is not None and monte_carlo < 1:
        raise BatchError(f"--monte-carlo {monte_carlo}: must be at least 1",
                         fix="give the number of samples, e.g. --monte-carlo 4")
    specs: list[RunSpec] = []
    seen: dict[str, RunSpec] = {}
    net_sha: dict[str, str] = {}
    nets: dict[str, Any] = {}

    def net_of(path: str):
        if path not in nets:
            from dwqc_cli.plant import read_network
            nets[path] = read_network(path)
        return nets[path]
    for f in files:
        loaded = load_scenario(f)
        base = loaded.scenario.model_dump(mode="json", exclude={"extends"})
        where = str(loaded.path)
        net = base["network"]
        if net not in net_sha:
            try:
                net_sha[net] = file_sha256(net)
            except OSError:
                raise ScenarioError("network file not found", file=net,
                                    fix="check 'network:' in the scenario") from None
        points = list(itertools.product(*[list(zip(a.values, a.texts)) for a in grid])) or [()]
        samples: list[int | None] = list(range(monte_carlo)) if monte_carlo else [None]
        for point in points:
            for i in samples:
                data = json.loads(json.dumps(base))
                if i is not None:
                    unc = dict(data.get("uncertainty") or {})
                    if not any(float(unc.get(k) or 0) > 0 for k in MC_DEFAULTS):
                        unc.update(MC_DEFAULTS)
                    data["uncertainty"] = unc
                params: dict[str, Any] = {}
                for axis, (value, text) in zip(grid, point):
                    _set_dotted(data, axis.key, value, where)
                    params[axis.key] = value
                s = None
                if i is not None:
                    s = mc_seed(seed, i)
                    data.setdefault("uncertainty", {})["seed"] = s
                what = ("--grid " + " ".join(f"{a.key}={t}" for a, (_, t) in zip(grid, point))
                        if grid else "Monte-Carlo sampling")
                sc = _validate(data, where, what)
                _check_network(sc, net_of(net), where, what if (grid or i is not None) else "")
                h = input_hash(sc, net_sha[net])
                rid = loaded.name + "".join(f"__{a.key}={_fmt_value(t)}"
                                            for a, (_, t) in zip(grid, point))
                if i is not None:
                    rid += f"__mc{i:03d}"
                rid = _SAFE.sub("_", rid)
                if not rid or rid.startswith("."):
                    rid = "_" + rid        # a run directory inside OUT/runs, never '.' or '..'
                if rid in seen:
                    if seen[rid].input_hash == h:
                        continue  # the same run listed twice
                    rid = f"{rid}-{h[:8]}"
                spec = RunSpec(run_id=rid, scenario_name=loaded.name, scenario_file=where,
                               params=params, mc_index=i, seed=s, input_hash=h,
                               scenario=sc.model_dump(mode="json", exclude={"extends"}),
                               files=tuple(str(p) for p in loaded.files),
                               hashes=dict(loaded.hashes))
                seen[rid] = spec
                specs.append(spec)
    return specs
