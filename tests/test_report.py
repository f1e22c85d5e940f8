"""The HTML report: built from real (short) closed-loop runs, checked for content and
self-containment. The browser check is in test_report_browser.py."""

from __future__ import annotations

import base64
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from dwqc_cli import api
from dwqc_cli.cli import app
from dwqc_cli.config import load_scenario
from dwqc_cli.results.report import plot_names, write_report
from dwqc_cli.results.report_data import load_run

ROOT = Path(__file__).resolve().parent.parent
IMG = re.compile(r'<img data-plot="([^"]+)" alt="[^"]*" src="data:image/png;base64,([^"]+)"')


def short_scenario(tmp: Path, base: str, name: str, hours: int = 12) -> Path:
    """``scenarios/<base>.yaml`` over ``hours`` (evaluation 2 h..end) with constant boosters, as
    one standalone file (so the tests do not depend on the library scenarios' controller)."""
    data = load_scenario(ROOT / "scenarios" / f"{base}.yaml").scenario.model_dump(
        mode="json", exclude={"extends"})
    data.update(name=name, controller={"type": "constant"},
                time={"duration": hours * 3600.0, "control_step": 300.0},
                evaluation={"start": 7200.0, "end": hours * 3600.0})
    p = tmp / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def add_states(run_dir: Path, soft: bool = True) -> None:
    """A states.parquet for two zones (zone B disturbed 10-12 h, ω ramping back) plus zones and
    switching events, as the RFMPC writes them."""
    kp = json.loads((run_dir / "kpis.json").read_text())
    t = np.arange(0, 12 * 3600 + 1, 300.0)
    rows = []
    for zone in ("A", "B"):
        for k, ts in enumerate(t):
            disturbed = zone == "B" and 10 * 3600 <= ts < 12 * 3600
            omega = 0.0 if disturbed else 1.0
            if soft and zone == "B" and 12 * 3600 <= ts < 12 * 3600 + 900:
                omega = (ts - 12 * 3600) / 900
            rows.append({"time_s": ts, "zone": zone, "state": "disturbed" if disturbed else "normal",
                         "controller": "fault" if disturbed else "nominal", "omega": omega,
                         "iterations": 3 + (k % 4)})
    pd.DataFrame(rows).to_parquet(run_dir / "states.parquet")
    nodes = kp["band_mg_L"].keys()
    half = len(list(nodes)) // 2
    ids = list(nodes)
    (run_dir / "partition.json").write_text(json.dumps({"zones": {"A": ids[:half], "B": ids[half:]}}))
    kp["switching_events"] = [{"time_s": 36000.0, "zone": "B", "from": "normal", "to": "disturbed"},
                              {"time_s": 43200.0, "zone": "B", "from": "disturbed", "to": "normal"}]
    (run_dir / "kpis.json").write_text(json.dumps(kp))


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """Two real runs: normal (report written by simulate) and the pipe 17 break."""
    tmp = tmp_path_factory.mktemp("report_runs")
    out = {}
    for base in ("normal", "pipe17_break"):
        res = api.simulate(short_scenario(tmp, base, base), tmp / "runs" / base)
        out[base] = res.run_dir
    return out


def images(html: str) -> dict[str, bytes]:
    return {name: base64.b64decode(b64) for name, b64 in IMG.findall(html)}


def test_simulate_writes_a_self_contained_report(runs):
    html = (runs["pipe17_break"] / "report.html").read_text()
    imgs = images(html)
    assert list(imgs) == ["run0-map", "run0-chlorine", "run0-boosters"]
    for name, data in imgs.items():
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 5000, name
    # no network: a strict CSP and no external references
    assert "default-src 'none'" in html
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", html)
    assert "<script" not in html
    # the label and the directory are the run's, never the staging directory's
    assert "<title>dwqc report — pipe17_break</title>" in html
    assert ".partial-" not in html
    assert f"<dd>{runs['pipe17_break'].resolve()}</dd>" in html
    kpis = json.loads((runs["pipe17_break"] / "kpis.json").read_text())
    for node in kpis["in_band_fraction"]:
        assert f"<td>{node}</td>" in html
    assert "pipe17: pipe break on link 17, 10:00 – 12:00 (2 h)" in html
    assert "±0.03 mg/L" in html
    assert "{'" not in html and "': " not in html         # no raw dict dumps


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
    assert f"<b>{percent(kpis['in_band_fraction_overall'])}</b> of the evaluation window" in head
    assert f"against <b>{percent(base['in_band_fraction_overall'])}</b> without control" in head
    assert "<time>10:00</time> fault pipe17 starts" in head
    assert "<time>12:00</time> fault pipe17 cleared" in head
    # everything about the solver is folded away below
    assert "<details><summary>" in html and "QP solves" in html.split("<details>")[1]
    assert "solve_ms" not in html.split("<details>")[0]


def test_percent_never_rounds_a_miss_up_and_clock_times_pass_midnight():
    from dwqc_cli.results.story import clock, percent

    assert percent(0.99996) == "99.9 %" and percent(1.0) == "100.0 %" and percent(None) == "–"
    assert percent(0.5) == "50.0 %"
    assert clock(10.0) == "10:00" and clock(10 + 5 / 60) == "10:05" and clock(30.0) == "+1d 06:00"
    # the end of a span at midnight closes its day: a 03:00-24 h window is 03:00 - 24:00
    assert clock(24.0) == "+1d 00:00" and clock(24.0, end=True) == "24:00"
    assert clock(48.0, end=True) == "+1d 24:00" and clock(30.0, end=True) == "+1d 06:00"
    assert clock(0.0, end=True) == "00:00"


def test_hour_ticks_every_6_hours_for_runs_up_to_three_days():
    from dwqc_cli.results.report_plots import hour_step

    assert hour_step(12) == hour_step(48) == hour_step(72) == 6.0
    assert hour_step(100) == 12.0 and hour_step(240) == 24.0


def test_unserved_nodes_are_listed(runs, tmp_path):
    d = tmp_path / "unserved"
    shutil.copytree(runs["pipe17_break"], d)
    kp = json.loads((d / "kpis.json").read_text())
    kp["unserved_nodes"] = [{"node": "15", "zone": "14", "state": "emergency", "from_h": 10.25,
                             "duration_h": 1.75, "out_of_band_h": 0.5},
                            {"node": "27", "reason": "delay past horizon", "delay_h": 30.0,
                             "detail": "node 27: the nearest booster reaches it after 30.0 h"}]
    (d / "kpis.json").write_text(json.dumps(kp))
    html = write_report([d], tmp_path / "r.html").read_text()
    table = html.split("<h3>Unserved nodes</h3>")[1].split("</table>")[0]
    assert "<td>15</td><td>14</td><td>emergency</td><td>10:15</td><td>1 h 45 min</td>" in table
    assert "<time>10:15</time> node 15 unserved" in html
    never = html.split("<h3>Nodes the boosters cannot serve</h3>")[1].split("</table>")[0]
    assert "<td>27</td><td>delay past horizon</td><td>node 27: the nearest booster" in never
    head = html.split('<section class="headline"')[1].split("</section>")[0]
    assert "The boosters cannot serve node 27 (delay past horizon)" in head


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


def test_boosters_that_control_nothing_are_found_from_the_partition(runs):
    run = load_run(runs["pipe17_break"])
    # the benchmark's normal state: boosters 8, 24 and 25 reach no monitored node
    assert set(run.zoneless_boosters) == {"8", "24", "25"}
    assert all(run.zones[b] for b in ("2", "5", "10", "14", "20"))
    assert [c["link"] for c in run.critical_pipes] == ["25"]


def test_report_shows_faulted_link_and_band_data(runs):
    run = load_run(runs["pipe17_break"])
    assert [f.link for f in run.faulted_links] == ["17"]
    assert run.safety_zone == pytest.approx(0.03)
    kpis = json.loads((runs["pipe17_break"] / "kpis.json").read_text())
    node = next(iter(kpis["chlorine_mg_L"]))
    t = run.chlorine.t_h
    win = (t >= 2) & (t <= 12)
    assert np.nanmin(run.chlorine.column(node)[win]) == pytest.approx(kpis["chlorine_mg_L"][node]["min"])
    assert run.band[node] == tuple(kpis["band_mg_L"][node])
    assert run.injection.values.shape == (len(t), 8)


def test_states_zones_and_switching_events_are_shown(runs, tmp_path):
    d = tmp_path / "with_states"
    shutil.copytree(runs["pipe17_break"], d)
    add_states(d)
    out = write_report([d], tmp_path / "r.html")
    html = out.read_text()
    assert list(images(html)) == ["run0-map", "run0-chlorine", "run0-boosters", "run0-states"]
    assert "switching events" in html and "<td>disturbed</td>" in html
    assert "state changes" in html  # per-zone solver table
    run = load_run(d)
    assert run.zones is not None and set(run.zones) == {"A", "B"}
    assert plot_names([run]) == list(images(html))


def test_cooperation_figure_with_the_centralised_comparison(runs, tmp_path):
    d = tmp_path / "with_coop"
    shutil.copytree(runs["pipe17_break"], d)
    add_states(d)
    t = np.arange(0, 6 * 3600 + 1, 300.0)
    cc = 1.0 + 0.1 * np.sin(t / 3600)
    cost = cc * np.where(np.arange(t.size) % 10 == 0, 1.03, 1.001)   # 1 step in 10 above 1 %
    pd.DataFrame({"time_s": t, "iterations": 1 + np.arange(t.size) % 3, "cost": cost,
                  "cost_centralized": cc}).to_parquet(d / "cooperation.parquet")
    html = write_report([d], tmp_path / "r.html").read_text()
    imgs = images(html)
    assert list(imgs)[-1] == "run0-cooperation" and imgs["run0-cooperation"][:4] == b"\x89PNG"
    assert plot_names([load_run(d)]) == list(imgs)
    # without the comparison only the sweeps are drawn: a smaller figure, still there
    pd.DataFrame({"time_s": t, "iterations": np.ones(t.size)}).to_parquet(d / "cooperation.parquet")
    small = images(write_report([d], tmp_path / "r2.html").read_text())["run0-cooperation"]
    assert len(small) < len(imgs["run0-cooperation"])
    # a file with no usable iterations is left out, and the plot list agrees
    pd.DataFrame({"time_s": t, "iterations": np.full(t.size, np.nan)}).to_parquet(d / "cooperation.parquet")
    none = images(write_report([d], tmp_path / "r3.html").read_text())
    assert "run0-cooperation" not in none and plot_names([load_run(d)]) == list(none)


def test_comparison_of_several_runs(runs, tmp_path):
    a, b = tmp_path / "soft", tmp_path / "hard"
    shutil.copytree(runs["normal"], a)
    shutil.copytree(runs["pipe17_break"], b)
    add_states(a, soft=True)
    add_states(b, soft=False)
    result = CliRunner().invoke(app, ["report", str(a), str(b), str(runs["normal"]),
                                      "--out", str(tmp_path / "cmp.html")])
    assert result.exit_code == 0, result.output
    html = (tmp_path / "cmp.html").read_text()
    names = list(images(html))
    assert names[:3] == ["compare-in-band", "compare-chlorine", "compare-omega"]
    assert {"run0-states", "run1-states", "run2-map"} <= set(names)
    assert "run2-states" not in names
    cmp = html.split('<section id="comparison">')[1].split("</section>")[0]
    for label in ("soft", "hard", "normal"):
        assert f"<td>{label}</td>" in cmp
    assert cmp.count("<tr>") == 4  # header + three runs


def test_report_errors_are_one_line(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["report", str(tmp_path), "--out", str(tmp_path / "x.html")])
    assert r.exit_code == 2
    assert "not a dwqc run directory" in r.output and "fix:" in r.output
    assert not (tmp_path / "x.html").exists()


def test_zones_from_partition_json_and_other_shapes():
    from dwqc_cli.results.report_data import _zones_from

    part = {"scenario": "x", "states": [
        {"name": "normal", "zones": [{"booster": "2", "nodes": ["3", "4"], "shared": []},
                                     {"booster": "5", "nodes": ["4", "6"], "shared": ["4"]}]},
        {"name": "pipe17", "zones": []}]}
    assert _zones_from(part) == {"2": ["3", "4"], "5": ["4", "6"]}
    assert _zones_from({"node_zone": {"3": "A", "4": "B", "6": "A"}}) == {"A": ["3", "6"], "B": ["4"]}
    assert _zones_from({"Z1": [1, 2]}) == {"Z1": ["1", "2"]}
    assert _zones_from([1, 2]) is None


def test_zones_from_rfmpc_state_names():
    from dwqc_cli.results.report_data import zones_from_state_names

    assert zones_from_state_names(["2+5+20", "8+10", "14"], ["2", "5", "8", "10", "14", "20"]) == \
        {"2+5+20": ["2", "5", "20"], "8+10": ["8", "10"], "14": ["14"]}
    assert zones_from_state_names(["A", "B"], ["2", "5"]) is None


def test_map_legend_names_every_marker_kind(runs):
    """Critical pipes, the faulted link, boosters that control nothing and each zone are in
    the map's legend, and the monitored nodes are coloured by their in-band share."""
    from matplotlib.figure import Figure

    from dwqc_cli.results.report_plots import _layout, _map_links, _map_nodes

    run = load_run(runs["pipe17_break"])
    fig = Figure()
    ax = fig.add_subplot()
    xy = _layout(run)
    labels = [h.get_label() for h in _map_links(ax, run, xy, False) + _map_nodes(fig, ax, run, xy, False)]
    assert "faulted link" in labels
    assert any(lab.startswith("critical pipe") for lab in labels)
    assert any(lab.startswith("booster controlling no monitored node") for lab in labels)
    assert {f"zone of booster {b}" for b in ("2", "5", "10", "14", "20")} <= set(labels)
    fills = [c for c in ax.collections if c.get_array() is not None]
    shares = [run.kpis["in_band_fraction"][n] for n in run.monitored]
    assert len(fills) == 1 and list(fills[0].get_array()) == pytest.approx(shares)


def test_simulate_reports_zones_from_the_partition_cache():
    """dwqc simulate of an MPC scenario hands the report the normal state's zones and
    critical pipes from the partition it cached, the same as partitioning again."""
    from dwqc_cli import pipeline
    from dwqc_cli.results import report_data

    loaded, net = pipeline.load_checked(ROOT / "scenarios" / "pipe17_break.yaml")
    pipeline.partition_states(loaded, net)
    got = report_data.cached_partition_facts(loaded, net)
    assert got is not None
    assert got == report_data.partition_facts(loaded.scenario.model_dump(mode="json"), net)
    assert any(got[0].values()) and got[1]
