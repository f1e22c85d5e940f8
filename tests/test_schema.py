"""The editor schema (schemas/scenario.schema.json) accepts what the loader accepts and rejects
typos: every shipped scenario and example validates with jsonschema (Draft 2020-12), misspelt
keys fail, and on generated fragments the schema and the loader agree."""

from __future__ import annotations

import json

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dwqc_cli.config.models import Scenario
from dwqc_cli.config.schema import SHORTHANDS, schema_text, shorthand_models
from dwqc_cli.config.units import parse_seconds

from conftest import ROOT, SCENARIOS

jsonschema = pytest.importorskip("jsonschema")

EXAMPLES = ROOT / "examples"


_SCHEMA = json.loads((ROOT / "schemas" / "scenario.schema.json").read_text())
_VALIDATOR = jsonschema.Draft202012Validator(_SCHEMA)


@pytest.fixture(scope="module")
def validator():
    jsonschema.Draft202012Validator.check_schema(_SCHEMA)
    return _VALIDATOR


def _files():
    files = sorted(SCENARIOS.glob("*.yaml")) + sorted(EXAMPLES.glob("**/*.yaml"))
    return [pytest.param(f, id=str(f.relative_to(ROOT))) for f in files]


@pytest.mark.parametrize("path", _files())
def test_every_shipped_scenario_and_example_validates(validator, path):
    data = yaml.safe_load(path.read_text())
    errors = [f"{list(e.absolute_path)}: {e.message}" for e in validator.iter_errors(data)]
    assert errors == []


def test_shipped_files_use_the_shorthands_the_schema_must_accept():
    """The files exercise integer ids and the band pair (else the test above proves less)."""
    texts = "\n".join(f.read_text() for f in SCENARIOS.glob("*.yaml"))
    assert "link: 17" in texts and "node: 2" in texts
    assert "band: [" in texts or "band: {" in texts


@pytest.mark.parametrize("path,key", [
    ("pipe17_break.yaml", ("controler",)),                      # top level of an overlay
    ("normal_base.yaml", ("timee",)),                           # top level of a full file
    ("pipe17_break.yaml", ("controller", "safety_zon")),         # nested in an overlay
    ("normal_base.yaml", ("time", "control_stp")),               # nested in a full file
])
def test_a_misspelt_key_is_rejected(validator, path, key):
    data = yaml.safe_load((SCENARIOS / path).read_text())
    node = data
    for k in key[:-1]:
        node = node.setdefault(k, {})
    node[key[-1]] = 1
    errors = list(validator.iter_errors(data))
    assert errors, f"{'.'.join(key)} accepted"


def test_a_misspelt_key_inside_a_list_item_is_rejected(validator):
    data = yaml.safe_load((SCENARIOS / "pipe17_break.yaml").read_text())
    data["faults"][0]["strat"] = "10:00"
    assert list(validator.iter_errors(data))


def test_network_is_required_only_without_extends(validator):
    data = yaml.safe_load((SCENARIOS / "pipe17_break.yaml").read_text())
    assert "network" not in data and not list(validator.iter_errors(data))
    del data["extends"]
    assert list(validator.iter_errors(data))


def test_every_model_shorthand_is_in_the_schema():
    """A model with a before-validator accepts another input form; the schema must know it."""
    assert shorthand_models() == set(SHORTHANDS)


def test_schema_is_generated():
    committed = json.loads((ROOT / "schemas" / "scenario.schema.json").read_text())
    assert committed == json.loads(schema_text()), "run `dwqc schema` to regenerate"


# --------------------------------------------------------------------------- loader == schema

def _loader_accepts(doc: dict) -> bool:
    try:
        Scenario.model_validate(doc)
    except ValueError:
        return False
    return True


ids = st.one_of(st.integers(min_value=0, max_value=10**6),
                st.text("0123456789abcJ-_", min_size=0, max_size=4), st.booleans(),
                st.floats(allow_nan=False, allow_infinity=False, width=32))
unit = st.sampled_from(["s", "min", "MIN", "h", "Hours", "d", "days", "sec", "x", "mn", "hh", ""])
times = st.one_of(
    st.integers(min_value=-10, max_value=10**6),
    st.builds(lambda h, m: f"{h}:{m:02d}", st.integers(0, 48), st.integers(0, 70)),
    st.builds(lambda n, sp, u: f"{n}{sp}{u}", st.integers(0, 500), st.sampled_from(["", " "]), unit),
    st.text("0123456789:. hmin", max_size=6))
pairs = st.lists(st.floats(0.0, 1.0, allow_nan=False), min_size=1, max_size=3)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(node=ids, link=ids, start=times, step=times,
       band=st.one_of(pairs, st.builds(lambda a, b: {"low": a, "high": b},
                                       st.floats(0, 0.3), st.floats(0.31, 1.0))),
       boosters=st.lists(st.one_of(ids, st.builds(lambda n: {"node": n}, ids)), max_size=2,
                         unique_by=str))
def test_schema_and_loader_agree_on_ids_times_and_shorthands(node, link, start, step, band,
                                                             boosters):
    validator = _VALIDATOR
    if isinstance(band, list) and len(band) == 2 and band[0] >= band[1]:
        band = [band[1], band[0] + 0.5]       # low < high is the loader's rule, not the schema's
    if isinstance(band, list) and len(band) == 2 and band[0] == band[1] - 0.5 == band[1]:
        return
    doc = {"network": "x.inp", "time": {"control_step": step}, "band": band,
           "boosters": boosters, "monitored": [node],
           "faults": [{"id": "f", "type": "pipe_break", "link": link, "start": start}]}
    if any(isinstance(x, float) and x.is_integer() for x in [node, *boosters]):
        return   # YAML 2.0 as a bare id: JSON Schema cannot tell it from the integer 2
    try:
        if parse_seconds(step) == 0:          # control_step > 0: a bound on the parsed time,
            doc["time"]["control_step"] = 1   # which a schema cannot state for '0 min'
    except ValueError:
        pass
    schema_ok = not list(validator.iter_errors(doc))
    loader_ok = _loader_accepts(doc)
    assert schema_ok == loader_ok, (doc, [e.message for e in validator.iter_errors(doc)])


@given(st.text(alphabet="0123456789:. hmsdinHMSDx", max_size=8))
def test_time_pattern_matches_what_parse_seconds_reads(text):
    from dwqc_cli.config.schema import time_pattern
    import re
    try:
        parse_seconds(text)
        ok = True
    except ValueError:
        ok = False
    assert bool(re.match(time_pattern(), text)) == ok, text
