"""Validation a user can act on: misnamed fields named, did-you-mean from the right model,
union errors that list the choices, times without a unit, elements that make no sense,
faults that change nothing, every problem of a file at once, every field documented."""

from __future__ import annotations

import typing

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from dwqc_cli import api
from dwqc_cli.config import load_scenario
from dwqc_cli.config.messages import _tag_of, _unwrap, model_at, unknown_key_fix
from dwqc_cli.config.models import Scenario

from conftest import INP, ROOT

GOOD = """\
network: {INP}
time: {duration: 12h, control_step: 5 min}
boosters: [{node: 5, initial: 0.3}, {node: 8, initial: 0.3}]
monitored: [13, 7]
controller: {type: rfmpc}
"""


def _problems(write_scenario, extra: str, base: str = GOOD) -> list[str]:
    return api.validate(write_scenario(base + extra))


def test_sensor_fault_with_value_instead_of_magnitude_names_magnitude(write_scenario):
    p = _problems(write_scenario, "faults: [{id: s, type: sensor_fault, node: 13, kind: bias, "
                                  "value: 0.05, start: '1:00'}]\n")
    assert len(p) == 1 and "faults[0]" in p[0]
    assert "takes 'magnitude'" in p[0] and "not 'value'" in p[0]
    assert p[0].endswith("(fix: write magnitude: 0.05)"), p[0]     # the fix, not "correct it"


@pytest.mark.parametrize("fault, words", [
    ("{id: s, type: sensor_fault, node: 13, kind: bias, start: '1:00'}", "needs 'magnitude'"),
    ("{id: s, type: sensor_fault, node: 13, kind: drift, magnitude: 0, start: '1:00'}",
     "changes nothing"),
    ("{id: s, type: sensor_fault, node: 13, kind: stuck, magnitude: 0.1, start: '1:00'}",
     "takes 'value'"),
    ("{id: s, type: sensor_fault, node: 13, kind: dropout, value: 0.1, start: '1:00'}",
     "takes neither"),
    ("{id: b, type: booster_failure, node: 5, mode: 'off', value: 0.2, start: '1:00'}",
     "'value' is for mode 'stuck'"),
    ("{id: b, type: booster_failure, node: 5, mode: off, start: '1:00'}",
     "YAML read the value as false (off/on/no/yes are booleans there)"),
])
def test_fault_fields_the_kind_does_not_read_are_refused(write_scenario, fault, words):
    p = _problems(write_scenario, f"faults: [{fault}]\n")
    assert len(p) == 1 and words in p[0], p


def test_a_sensor_fault_no_controller_reads_changes_nothing(write_scenario):
    base = GOOD.replace("controller: {type: rfmpc}", "controller: {type: constant}")
    p = _problems(write_scenario, "faults: [{id: s, type: sensor_fault, node: 13, kind: bias, "
                                  "magnitude: 0.05, start: '1:00'}]\n", base)
    assert len(p) == 1 and "changes nothing" in p[0] and "'constant'" in p[0]


def test_a_break_of_a_pipe_the_inp_closes_changes_nothing(tmp_path):
    net1 = (ROOT / "inp" / "Net1.inp").read_text()
    closed = net1.replace("[STATUS]\n;ID              \tStatus/Setting\n",
                          "[STATUS]\n;ID              \tStatus/Setting\n 12\tClosed\n")
    assert closed != net1
    (tmp_path / "n.inp").write_text(closed)
    (tmp_path / "s.yaml").write_text(
        "network: n.inp\ntime: {duration: 6h}\nboosters: [{node: 10, initial: 0.5}]\n"
        "monitored: [11]\ncontroller: {type: pi}\nfaults:\n"
        "  - {id: b, type: pipe_break, link: 12, start: '1:00'}\n"
        "  - {id: v, type: valve_fault, link: 21, status: open, start: '1:00'}\n")
    p = api.validate(tmp_path / "s.yaml")
    assert len(p) == 2, p
    assert "pipe 12 is closed in n.inp already" in p[0] and "changes nothing" in p[0]
    assert "faults[1] (v).status" in p[1] and "stuck open changes nothing" in p[1]


def test_unknown_fault_type_names_the_choices_and_the_closest(write_scenario):
    p = _problems(write_scenario, "faults: [{id: a, type: pipe_brake, link: 17, start: '1:00'}]\n")
    assert len(p) == 1
    assert ("unknown fault type 'pipe_brake'; choose one of pipe_break, pipe_leak, valve_fault, "
            "pump_failure, booster_failure, sensor_fault (did you mean 'pipe_break'?)") in p[0]
    p = _problems(write_scenario, "", GOOD.replace("type: rfmpc", "type: rfmcp"))
    assert "unknown controller type 'rfmcp'; choose one of" in p[0] and "'rfmpc'?" in p[0]
    p = _problems(write_scenario, "faults: [{id: s, type: sensor_fault, node: 13, kind: biass, "
                                  "magnitude: 0.05, start: '1:00'}]\n")
    assert "'biass' is not one of bias, drift" in p[0] and "did you mean 'bias'?" in p[0]


def test_did_you_mean_comes_from_the_keys_own_model(write_scenario):
    # 'mode' is a field of other models (booster_failure, rfmpc), not of a pipe break
    p = _problems(write_scenario, "faults: [{id: a, type: pipe_break, link: 17, start: '1:00', "
                                  "mode: x}]\n")
    assert "unknown key 'mode'" in p[0] and "did you mean 'mode'" not in p[0]
    assert "the keys here are end, id, link, outflow, start, type" in p[0]
    p = _problems(write_scenario, "", GOOD.replace("type: rfmpc", "type: rfmpc, modee: central"))
    assert "did you mean 'mode'?" in p[0]
    p = _problems(write_scenario, "", GOOD.replace("type: rfmpc}", "type: rfmpc, weights: "
                                                   "{trackng: 1}}"))
    assert "controller.weights.trackng" in p[0] and "did you mean 'tracking'?" in p[0]


def _model_paths():
    """(pydantic raw location prefix, model) for every model reachable from Scenario."""
    out, todo, seen = [], [((), Scenario)], set()
    while todo:
        loc, m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        out.append((loc, m))
        for name, f in m.model_fields.items():
            at, members = (*loc, name), []
            for tp in _unwrap(f.annotation):
                if typing.get_origin(tp) in (list, dict):
                    at = (*at, 0 if typing.get_origin(tp) is list else "x")
                    members += _unwrap(typing.get_args(tp)[-1])
                else:
                    members.append(tp)
            models = [c for c in members if isinstance(c, type) and issubclass(c, BaseModel)]
            for c in models:
                tag = _tag_of(c)
                if len(models) > 1 and not tag:
                    continue    # the union's member for registered types: no fields of its own
                todo.append(((*at, tag) if len(models) > 1 and tag else at, c))
    return out


MODEL_PATHS = _model_paths()
ALL_FIELDS = sorted({n for _, m in MODEL_PATHS for n in m.model_fields})


def test_every_model_is_reached():
    names = {m.__name__ for _, m in MODEL_PATHS}
    assert {"PipeBreak", "SensorFault", "Weights", "Cooperation", "BreakOutflow",
            "HydraulicsSettings", "Source"} <= names
    for loc, m in MODEL_PATHS:
        assert model_at(Scenario, (*loc, "anything")) is m, (loc, m)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MODEL_PATHS),
       st.one_of(st.sampled_from(ALL_FIELDS),
                 st.sampled_from(ALL_FIELDS).map(lambda s: s[:-1] or "x"),
                 st.sampled_from(ALL_FIELDS).map(lambda s: s + "s"),
                 st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)))
def test_did_you_mean_never_suggests_the_key_itself(where, key):
    loc, model = where
    fix = unknown_key_fix(Scenario, (*loc, key))
    if fix.startswith("did you mean"):
        suggested = fix.split("'")[1]
        assert suggested != key
        assert suggested in model.model_fields     # from the key's own model


def test_times_without_a_unit_are_read_as_seconds_with_a_note(write_scenario):
    path = write_scenario(GOOD.replace("control_step: 5 min", "control_step: 10")
                          + "evaluation: {start: 3600}\n")
    loaded = load_scenario(path)
    assert loaded.scenario.time.control_step == 10.0
    notes = loaded.notes
    assert any("time.control_step: 10 has no unit and is read as 10 s" in n
               and "'10 s'" in n and "'10 min' if minutes were meant" in n for n in notes), notes
    assert any("evaluation.start: 3600" in n and "3600 s (1 h)" in n for n in notes), notes
    assert load_scenario(write_scenario(GOOD, name="u.yaml")).notes == ()


def test_an_unquoted_clock_time_is_a_clock_time(write_scenario):
    """YAML 1.1 (PyYAML) reads unquoted 13:10 as the base-60 number 790; dwqc's loader reads
    it as the text, so a fault at 13:10 starts at 13 h 10 min, like '13:10' quoted, with no
    note; a batch --grid value the same."""
    from dwqc_cli.batch.expand import parse_grid
    body = GOOD + ("faults:\n  - {id: a, type: pipe_break, link: 17, start: 13:10, "
                   "end: 14:00:30}\nevaluation: {start: 1:30}\n")
    loaded = load_scenario(write_scenario(body))
    f = loaded.scenario.faults[0]
    assert (f.start, f.end) == (13 * 3600 + 600, 14 * 3600 + 30)
    assert loaded.scenario.evaluation.start == 5400
    assert loaded.notes == ()
    axis = parse_grid(["faults.0.start=13:10,7200"])[0]
    assert axis.values == ("13:10", 7200)
    assert parse_grid(["faults.0.start=2020-02-30"])[0].values == ("2020-02-30",)   # no date
    # a length of time written h:mm is read so, with a note (YAML 1.1 read 5:00 as 300 s)
    step = load_scenario(write_scenario(GOOD.replace("control_step: 5 min", "control_step: 0:10"),
                                        name="s.yaml"))
    assert step.scenario.time.control_step == 600.0
    assert any("time.control_step: '0:10' is a length of time read as 0 h 10 min" in n
               and "'0 min 10 s' if that was meant" in n for n in step.notes), step.notes


def test_boosters_and_monitored_nodes_that_make_no_sense_are_refused(write_scenario):
    p = _problems(write_scenario, "", GOOD.replace("{node: 8, initial: 0.3}", "{node: 17}")
                  .replace("[13, 7]", "[13, 100]"))
    assert len(p) == 2, p
    assert "booster node '17' is a tank" in p[0] and "residence time" in p[0]
    assert "monitored node '100' is a reservoir" in p[1] and "no booster changes" in p[1]
    p = _problems(write_scenario, "", GOOD.replace("{node: 8, initial: 0.3}", "{node: 100}"))
    assert "booster node '100' is a reservoir" in p[0] and "fixed source" in p[0]


def test_every_problem_of_a_file_at_once(write_scenario):
    """Two schema errors and two network errors: all four reported by validate and simulate."""
    body = GOOD.replace("{node: 8, initial: 0.3}", "{node: 999}").replace(
        "[13, 7]", "[13, 555]") + (
        "faults:\n  - {id: a, type: pipe_brake, link: 17, start: '1:00'}\n"
        "  - {id: s, type: sensor_fault, node: 13, kind: bias, value: 0.05, start: '1:00'}\n")
    p = api.validate(write_scenario(body))
    assert len(p) == 4, p
    assert any("pipe_brake" in x for x in p) and any("'magnitude'" in x for x in p)
    assert any("booster node '999'" in x for x in p) and any("monitored node '555'" in x
                                                             for x in p)
    from dwqc_cli.errors import ScenarioError
    with pytest.raises(ScenarioError) as exc:
        api.load_checked(write_scenario(body, name="t.yaml"))
    assert len(exc.value.problems) == 4


def _props(d):
    for name, ps in d.get("properties", {}).items():
        yield name, ps
    for b in d.get("anyOf", []):
        if isinstance(b, dict):
            yield from _props(b)


def test_every_schema_property_has_a_description():
    schema = api.scenario_json_schema()
    missing = [f"{name}.{prop}" for name, d in schema["$defs"].items()
               for prop, ps in _props(d) if not ps.get("description")]
    assert not missing, missing
