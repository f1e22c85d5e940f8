"""Scenario models and loader: defaults, shorthand, extends, located errors, property tests."""

from __future__ import annotations

import json

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.config.units import parse_seconds
from dwqc_cli.errors import ScenarioError

from conftest import ROOT, SCENARIOS


def test_pipe17_extends_normal_and_fills_defaults():
    ls = load_scenario(SCENARIOS / "pipe17_break.yaml")
    sc = ls.scenario
    assert sc.name == "pipe17_break"
    assert sc.booster_ids == ["2", "5", "8", "10", "14", "20", "25", "24"]
    assert sc.monitored_ids == ["3", "4", "6", "7", "9", "11", "12", "13", "15", "16", "22", "23", "27"]
    (f,) = sc.faults
    assert (f.type, f.link, f.start, f.end) == ("pipe_break", "17", 36000.0, 43200.0)
    assert sc.time.control_step == 300.0 and sc.time.duration == 172800.0
    assert sc.band.low == 0.25 and sc.band.high == 0.35
    assert [f.name for f in ls.files][:2] == ["pipe17_break.yaml", "normal.yaml"]
    assert all(h for h in ls.hashes.values())


def test_every_shipped_scenario_validates_and_names_the_schema():
    files = sorted(SCENARIOS.glob("*.yaml"))
    assert len(files) >= 7
    for f in files:
        assert f.read_text().startswith("# yaml-language-server: $schema="), f
        assert api.validate(f) == [], f


def test_committed_schema_matches_models():
    committed = json.loads((ROOT / "schemas" / "scenario.schema.json").read_text())
    assert committed == json.loads(api.schema_text()), "run `dwqc schema` to regenerate"


@pytest.mark.parametrize("text,seconds", [
    (300, 300.0), ("10:00", 36000.0), ("0:05", 300.0), ("10:00:30", 36030.0), ("48h", 172800.0),
    ("5 min", 300.0), ("90s", 90.0), ("2d", 172800.0), ("1.5 h", 5400.0)])
def test_time_forms(text, seconds):
    assert parse_seconds(text) == seconds


@given(st.integers(min_value=0, max_value=10**7))
def test_time_roundtrip_hours_minutes(s):
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    assert parse_seconds(f"{h}:{m:02d}:{sec:02d}") == s
    assert parse_seconds(f"{s}s") == s


def test_extends_cycle_is_reported(write_scenario):
    write_scenario("extends: b.yaml\nnetwork: {INP}\n", "a.yaml")
    b = write_scenario("extends: a.yaml\nnetwork: {INP}\n", "b.yaml")
    with pytest.raises(ScenarioError, match="cycle"):
        load_scenario(b)


def test_all_schema_problems_reported_at_once(write_scenario):
    p = write_scenario("""
        network: {INP}
        colour: blue
        boosters: [{node: 5, u_min: 0.8, u_max: 0.2}]
        time: {control_step: -5}
        """)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    probs = e.value.problems
    assert len(probs) == 3
    assert any("unknown key 'colour'" in p and "(line 3)" in p for p in probs)
    assert any("u_min 0.8 exceeds u_max 0.2" in p for p in probs)
    assert any("time.control_step" in p for p in probs)


# --------------------------------------------------------------------------- property tests

_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10, 10**6), st.floats(allow_nan=True),
                     st.text(max_size=8))
_keys = st.sampled_from(["network", "time", "boosters", "monitored", "faults", "controller", "band",
                         "duration", "control_step", "type", "node", "link", "start", "end",
                         "u_min", "u_max", "extends", "quality", "uncertainty", "x"])
_docs = st.recursive(_scalars, lambda c: st.one_of(st.lists(c, max_size=4),
                                                   st.dictionaries(_keys, c, max_size=5)),
                     max_leaves=25)


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(_keys, _docs, max_size=8))
def test_random_documents_never_crash_the_loader(tmp_path_factory, doc):
    d = tmp_path_factory.mktemp("h")
    p = d / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    try:
        load_scenario(p)
    except ScenarioError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=80, deadline=None)
@given(st.text(max_size=200))
def test_random_text_never_crashes_the_loader(tmp_path_factory, text):
    p = tmp_path_factory.mktemp("t") / "s.yaml"
    p.write_text(text)
    try:
        load_scenario(p)
    except ScenarioError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["2", "5", "8", "10", "14", "20", "25", "24", "999"]), unique=True,
                min_size=1, max_size=5),
       st.floats(0, 2), st.floats(0, 2))
def test_valid_structures_validate_or_name_the_problem(tmp_path_factory, boosters, a, b):
    from conftest import INP
    p = tmp_path_factory.mktemp("v") / "s.yaml"
    p.write_text(yaml.safe_dump({"network": str(INP), "boosters": [
        {"node": n, "u_min": a, "u_max": b} for n in boosters], "monitored": ["13"]}))
    problems = api.validate(p)
    bad_bounds = a > b
    bad_node = "999" in boosters
    assert bool(problems) == (bad_bounds or bad_node)
    if bad_node and not bad_bounds:
        assert any("'999' is not a node" in x for x in problems)


def test_extends_replaces_a_mapping_whose_type_changes(write_scenario):
    base = write_scenario("""
        network: {INP}
        controller: {type: rfmpc, mode: decentralized, move_blocking: 12}
        """, "base.yaml")
    child = write_scenario(f"extends: {base}\ncontroller: {{type: none}}\n", "child.yaml")
    same = write_scenario(f"extends: {base}\ncontroller: {{move_blocking: 6}}\n", "same.yaml")
    assert load_scenario(child).scenario.controller.type == "none"
    c = load_scenario(same).scenario.controller
    assert (c.type, c.mode, c.move_blocking) == ("rfmpc", "decentralized", 6)


def test_validation_messages_read_as_dwqc_not_pydantic(tmp_path):
    """A value a validator refuses reads as one dwqc line (file, field with its line, the
    reason, the fix), without pydantic's 'Value error,' prefix."""
    f = tmp_path / "b.yaml"
    f.write_text(f"extends: {SCENARIOS / 'normal.yaml'}\nname: b\nband: {{low: 0.5, high: 0.4}}\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(f)
    line = err.value.one_line()
    assert "band (line 3)" in line and "low 0.5 must be below high 0.4" in line
    assert "Value error" not in line
