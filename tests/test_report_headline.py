"""The report's headline, its first screen: a hydraulics warning before any percentage, the
result and its chlorine against constant dosing (sentence and cards), cards outside the band
flagged, the fault timeline; solver terms only in the details. Built from real short runs
(test_report's fixture) with kpis.json records changed where a case needs them."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from dwqc_cli.results.report import write_report

from test_hydraulics_physical import negative  # noqa: F401 - a pytest fixture
from test_report import runs  # noqa: F401 - the module's real runs (a pytest fixture)


def test_headline_comes_first_with_the_result_against_the_uncontrolled_baseline(runs):
    from dwqc_cli.results.story import percent
    from dwqc_cli.results.tables import read_parquet_metadata

    d = runs["pipe17_break"]
    html = (d / "report.html").read_text()
    main = html.split("<main>")[1]
    assert main.startswith('<section class="headline" id="run0-headline">')
    head = main.split("</section>")[0]
    kpis = json.loads((d / "kpis.json").read_text())
    base = read_parquet_metadata(d / "baseline.parquet")
    assert base["in_band_fraction_overall"] != kpis["in_band_fraction_overall"]
    assert (f'<p class="lede">{percent(kpis["in_band_fraction_overall"])} in band, using '
            f'{kpis["chlorine_injected_kg"]:.2f} kg of chlorine.</p>') in head
    assert f"without control (no dwqc dosing: the network's own chlorine sources, same plant and faults) <b>" \
           f"{percent(base['in_band_fraction_overall'])}</b> in band" in head
    assert "<time>10:00</time> fault pipe17 starts" in head
    assert "<time>12:00</time> fault pipe17 cleared" in head
    # everything about the solver is folded away below
    assert '<details class="more"><summary>' in html
    assert "optimisation solves (QPs)" in html.split('<details class="more">')[1]
    assert "solve_ms" not in html.split("<details")[0]


def test_headline_judges_the_run_where_the_band_was_within_reach(runs, tmp_path):
    """Where part of the node-steps are out of every schedule's reach, the headline also gives
    the in-band share over the rest (kpis in_band_fraction_where_attainable)."""
    d = tmp_path / "reach"
    shutil.copytree(runs["pipe17_break"], d)
    kp = json.loads((d / "kpis.json").read_text())
    kp.update({"in_band_fraction_where_attainable": 0.995, "attainable_fraction": 0.9})
    (d / "kpis.json").write_text(json.dumps(kp))
    head = write_report([d], tmp_path / "r.html").read_text().split(
        '<section class="headline"')[1].split("</section>")[0]
    assert "in band where the boosters could hold it (90" in head
    full = write_report([runs["pipe17_break"]], tmp_path / "full.html").read_text()
    assert "could hold it" not in full.split('<section class="headline"')[1].split("</section>")[0]


def _with_kpis(src: Path, dst: Path, **changes) -> Path:
    shutil.copytree(src, dst)
    kp = json.loads((dst / "kpis.json").read_text())
    kp.update(changes)
    (dst / "kpis.json").write_text(json.dumps(kp))
    return dst


def _headline_of(html: str) -> str:
    return html.split('<section class="headline"')[1].split("</section>")[0]


def test_headline_tells_the_cost_story_and_flags_cards_outside_the_band(runs, tmp_path):
    """With a constant-dosing comparison the first sentence gives both in-band shares and
    both chlorine masses with the difference; the chlorine card says it too; the lowest
    chlorine card is flagged when it is below the node's band."""
    kp = json.loads((runs["pipe17_break"] / "kpis.json").read_text())
    node = next(iter(kp["chlorine_mg_L"]))
    band = {n: [float(x) for x in v] for n, v in kp["band_mg_L"].items()}
    inside = {n: {**v, "min": max(float(v["min"]), band[n][0] + 0.01),
                  "max": min(float(v["max"]), band[n][1] - 0.01)}
              for n, v in kp["chlorine_mg_L"].items()}
    low = {**inside, node: {**inside[node], "min": band[node][0] - 0.008}}
    kg = kp["chlorine_injected_kg"]
    d = _with_kpis(runs["pipe17_break"], tmp_path / "cost", chlorine_mg_L=low,
                   in_band_fraction_overall=0.9993,
                   constant_dosing={"in_band_fraction_overall": 0.991,
                                    "chlorine_injected_kg": kg / 1.6})
    head = _headline_of(write_report([d], tmp_path / "r.html").read_text())
    assert (f'<p class="lede">99.9 % in band vs 99.1 % with constant dosing, using {kg:.2f} kg '
            f'of chlorine vs {kg / 1.6:.2f} kg (+60 %).</p>') in head
    assert f"chlorine used; constant dosing {kg / 1.6:.2f} kg (+60 %)" in head
    flagged = re.findall(r'<div class="card ([^"]*)"><b>([^<]*)</b><span>([^<]*)</span>'
                         r'(?:<em class="flag">([^<]*)</em>)?', head)
    lowest = next(c for c in flagged if c[2].startswith("lowest chlorine"))
    lo, hi = band[node]
    assert lowest[:3] == ("bad flagged", f"{lo - 0.008:.3f} mg/L", f"lowest chlorine (node {node})")
    assert lowest[3] == f"⚠ below the band {lo:g}–{hi:g} mg/L"
    # every node inside its band: no card flagged
    ok = _with_kpis(runs["pipe17_break"], tmp_path / "inside", chlorine_mg_L=inside)
    plain = _headline_of(write_report([ok], tmp_path / "ok.html").read_text())
    assert "lowest chlorine" in plain and 'class="flag"' not in plain and "flagged" not in plain
    # no solver terms on the first screen; the safety margin is explained in the details
    d2 = _with_kpis(runs["pipe17_break"], tmp_path / "margin",
                    solver={**kp["solver"], "infeasible_steps": 120})
    html = write_report([d2], tmp_path / "m.html").read_text()
    head = _headline_of(html)
    for jargon in ("feasible", "QP", "OSQP", "slack", "infeasible"):
        assert jargon not in head
    more = html.split('<details class="more">')[1]
    assert "Safety margin: at 120 of 144 control steps" in more
    assert "not a fault" in more


def test_headline_says_first_when_the_hydraulics_are_not_physical(runs, tmp_path):
    """kpis.json hydraulics.physical false: its message is the headline's first text, before
    any percentage; a run without the record (older kpis.json) reports as before."""
    msg = ("EPANET's demand-driven hydraulics give negative pressures at 101 of 114 junctions "
           "(down to -7.9 m): the results below are not physical")
    d = _with_kpis(runs["pipe17_break"], tmp_path / "neg", hydraulics={
        "physical": False, "negative_pressure_junctions": 101, "junctions": 114,
        "min_pressure": -7.9, "pressure_unit": "m", "steps_negative": 144, "message": msg})
    head = _headline_of(write_report([d], tmp_path / "r.html").read_text())
    body = head.split("</h2>", 1)[1]
    assert body.startswith(f'<p class="alarm" role="alert">{msg.replace(chr(39), "&#x27;")}</p>')
    assert "%" not in re.sub(r"<[^>]+>", "", head.split("</h2>", 1)[0])
    ok = _with_kpis(runs["pipe17_break"], tmp_path / "ok", hydraulics={
        "physical": True, "negative_pressure_junctions": 0, "junctions": 25,
        "min_pressure": 12.0, "pressure_unit": "m", "steps_negative": 0, "message": "fine"})
    assert 'class="alarm"' not in write_report([ok], tmp_path / "ok.html").read_text()


def test_a_real_negative_pressure_run_is_called_out_first(negative):
    """Net1 with a demand raised until its demand-driven pressures go negative (the fixture
    of test_hydraulics_physical): the report written by simulate opens its headline with the
    warning, before any percentage; the PDA variant of the same run has no warning."""
    from dwqc_cli import api

    res = api.simulate(negative / "neg.yaml", negative / "runs" / "neg_report")
    html = (res.run_dir / "report.html").read_text()
    head = _headline_of(html)
    body = head.split("</h2>", 1)[1]
    assert body.startswith('<p class="alarm" role="alert">'), body[:300]
    alarm = body.split("</p>", 1)[0]
    assert re.search(r"negative pressure at \d+ of 9 junctions \(down to -\d", alarm), alarm
    assert "demand_model: PDA" in alarm
    before = re.sub(r"<[^>]+>", " ", html.split("<main>")[1].split('<p class="alarm"')[0])
    assert "%" not in before
    assert res.kpis["hydraulics"]["physical"] is False
    fixed = api.simulate(negative / "pda.yaml", negative / "runs" / "pda_report")
    assert 'class="alarm"' not in (fixed.run_dir / "report.html").read_text()
    # comparing the two: the comparison's headline names the run that is not physical first
    both = write_report([res.run_dir, fixed.run_dir], negative / "both.html").read_text()
    cmp = both.split('<section class="headline" id="comparison"><h2>Comparison</h2>')[1].split(
        "</section>")[0]
    assert cmp.startswith('<p class="alarm" role="alert">neg_report: ')
    assert cmp.count('class="alarm"') == 1 and "pda_report: " not in cmp.split("</p>")[0]
