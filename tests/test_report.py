"""The HTML report: built from real (short) closed-loop runs, checked for content and
self-containment. The browser check is in test_report_browser.py."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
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
from dwqc_cli.results.story import percent

ROOT = Path(__file__).resolve().parent.parent
FIG = re.compile(r'<script type="application/json" data-fig="([^"]+)">(.*?)</script>', re.S)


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


def figures(html: str) -> dict[str, dict]:
    """The page's figures, name -> Plotly figure dict, in page order."""
    return {name: json.loads(text) for name, text in FIG.findall(html)}


def valid(fig: dict) -> dict:
    """``fig`` checked by plotly's own validators (a misspelt property raises)."""
    import plotly.graph_objects as go

    go.Figure(fig)
    return fig


def trace(fig: dict, name: str) -> dict:
    found = [t for t in fig["data"] if t.get("name") == name]
    assert len(found) == 1, [t.get("name") for t in fig["data"]]
    return found[0]


def ms(hours: float) -> int:
    return int(round(hours * 3_600_000))


def test_simulate_writes_a_self_contained_report(runs):
    html = (runs["pipe17_break"] / "report.html").read_text()
    figs = figures(html)
    assert list(figs) == ["run0-chlorine", "run0-fault0", "run0-map", "run0-boosters"]
    for name, fig in figs.items():
        valid(fig)
        assert fig["data"] and fig["layout"]["height"] >= 300, name
        assert f'<div class="plot" id="plot-{name}" data-plot="{name}"' in html
    # plotly.js once, inline; the CSP allows exactly the page's two inline scripts
    from dwqc_cli.results.report_plotly import csp_hash, plotly_js
    scripts = re.findall(r"<script>(.*?)</script>", html, re.S)
    assert len(scripts) == 2 and scripts[0] == plotly_js() and html.count("plotly.js v") == 1
    csp = re.search(r'http-equiv="Content-Security-Policy" content="([^"]+)"', html).group(1)
    assert "default-src 'none'" in csp and "unsafe-eval" not in csp
    assert re.search(r"script-src ([^;]+)", csp).group(1).split() == [csp_hash(x) for x in scripts]
    # no network: no external references (outside plotly.js's own source text), no script
    # or style from elsewhere; the CSP forbids them anyway
    page = html.replace(scripts[0], "")
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", page)
    assert "<script src" not in page and "cdn" not in page.lower()
    # the label and the directory are the run's, never the staging directory's
    assert "<title>dwqc report — pipe17_break</title>" in html
    assert ".partial-" not in html
    assert f"<dd>{runs['pipe17_break'].resolve()}</dd>" in html
    kpis = json.loads((runs["pipe17_break"] / "kpis.json").read_text())
    for node in kpis["in_band_fraction"]:
        assert f"<td>{node}</td>" in html
    assert "pipe17: pipe break on link 17, 10:00 – 12:00 (2 h)" in html
    assert "0.03 mg/L" in html
    page = html.split("<script>")[0]
    assert "{'" not in page and "': " not in page         # no raw dict dumps


def test_percent_never_rounds_a_miss_up_and_clock_times_pass_midnight():
    from dwqc_cli.results.story import clock, percent

    assert percent(0.99996) == "99.9 %" and percent(1.0) == "100.0 %" and percent(None) == "–"
    assert percent(0.5) == "50.0 %"
    assert clock(10.0) == "10:00" and clock(10 + 5 / 60) == "10:05" and clock(30.0) == "+1d 06:00"
    # the end of a span at midnight closes its day: a 03:00-24 h window is 03:00 - 24:00
    assert clock(24.0) == "+1d 00:00" and clock(24.0, end=True) == "24:00"
    assert clock(48.0, end=True) == "+1d 24:00" and clock(30.0, end=True) == "+1d 06:00"
    assert clock(0.0, end=True) == "00:00"


def test_time_axes_show_clock_time_and_every_axis_has_its_unit(runs):
    """x in ms from the start on a date axis shown as hh:mm (day N on hover), the same clock
    as the text; every y axis names its unit."""
    run = load_run(runs["pipe17_break"])
    from dwqc_cli.results import report_plots as plots

    figs = [plots.chlorine_figure(run), plots.booster_figure(run),
            plots.fault_zoom(run, run.faults[0])]
    for fig in figs:
        ax = fig["layout"]["xaxis"]
        assert ax["type"] == "date" and ax["tickformat"] == "%H:%M"
        assert "day %-j" in ax["hoverformat"] and "hh:mm" in ax["title"]["text"]
        for key, axis in fig["layout"].items():
            if key.startswith("yaxis"):
                assert re.search(r"\((mg/L|mg/min|0\.\.1)", axis["title"]["text"]), (key, axis)
    assert figs[0]["layout"]["xaxis"]["range"] == [0, ms(12)]
    assert "booster set-point (mg/L)" == figs[1]["layout"]["yaxis"]["title"]["text"]
    assert figs[0]["data"][0]["x"][:2] == [0, ms(5 / 60)]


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
    assert "the detail names it" not in html           # no record carries a fault
    kp["unserved_nodes"][1]["faults"] = ["f1"]
    (d / "kpis.json").write_text(json.dumps(kp))
    faulted = write_report([d], tmp_path / "f.html").read_text()
    assert "Where a fault acts before or during those hours the detail names it" in faulted
    head = html.split('<section class="headline"')[1].split("</section>")[0]
    assert "The boosters cannot serve node 27 (delay past horizon)" in head


def test_per_node_table_shows_constant_dosing_next_to_the_controller(runs, tmp_path):
    """A node the controller holds worse than constant dosing shows it in its own row."""
    d = tmp_path / "const"
    shutil.copytree(runs["pipe17_break"], d)
    kp = json.loads((d / "kpis.json").read_text())
    nodes = list(kp["in_band_fraction"])
    const = {n: round(0.5 + 0.01 * i, 4) for i, n in enumerate(nodes)}
    kp["constant_dosing"] = {"in_band_fraction": const, "in_band_fraction_overall": 0.55}
    (d / "kpis.json").write_text(json.dumps(kp))
    html = write_report([d], tmp_path / "r.html").read_text()
    per = html.split("<h3>Per monitored node</h3>")[1].split("</table>")[0]
    assert "<th>in band at constant dosing</th>" in per
    for n in nodes:
        cells = re.findall(r"<td[^>]*>(.*?)</td>", re.search(
            rf"<tr><td>{re.escape(n)}</td>(.*?)</tr>", per).group(1))
        assert cells[2] == f"{100 * const[n]:.1f} %"    # band, controller's share, constant's
    plain = write_report([runs["pipe17_break"]], tmp_path / "p.html").read_text()
    assert "in band at constant dosing" not in plain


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
    figs = figures(html)
    assert list(figs) == ["run0-chlorine", "run0-fault0", "run0-map", "run0-boosters",
                          "run0-states"]
    assert "switching events" in html and "<td>disturbed</td>" in html
    assert "state changes" in html  # per-zone solver table
    run = load_run(d)
    assert run.zones is not None and set(run.zones) == {"A", "B"}
    assert plot_names([run]) == list(figs)
    states = valid(figs["run0-states"])
    disturbed = trace(states, "disturbed")               # zone B 10-12 h, one bar
    assert disturbed["y"] == ["zone B"] and disturbed["base"] == [ms(10)]
    assert disturbed["x"] == [ms(2)]
    omega = trace(states, "ω zone B")
    assert omega["line"]["shape"] == "hv" and omega["yaxis"] == "y2"
    assert min(omega["y"]) == 0.0 and max(omega["y"]) == 1.0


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
    figs = figures(html)
    assert list(figs)[-1] == "run0-cooperation"
    coop = valid(figs["run0-cooperation"])
    sweeps = trace(coop, "sweeps per step")
    assert len(sweeps["y"]) == t.size and sweeps["line"]["shape"] == "hv"
    gap = coop["data"][1]
    assert gap["yaxis"] == "y2" and len(gap["y"]) == t.size
    assert gap["y"][0] == pytest.approx(3.0, rel=1e-3) and gap["y"][1] == pytest.approx(0.1, rel=1e-3)
    within = float(np.mean(np.arange(t.size) % 10 != 0))          # 65 of 73 steps
    assert f"within 1 % at {percent(within)} of steps" in gap["name"]
    assert coop["layout"]["yaxis2"]["type"] == "log"
    assert [sh["y0"] for sh in coop["layout"]["shapes"]] == [1.0]      # the 1 % line
    assert plot_names([load_run(d)]) == list(figs)
    # without the comparison only the sweeps are drawn, still there
    pd.DataFrame({"time_s": t, "iterations": np.ones(t.size)}).to_parquet(d / "cooperation.parquet")
    small = figures(write_report([d], tmp_path / "r2.html").read_text())["run0-cooperation"]
    assert len(small["data"]) == 1
    # a file with no usable iterations is left out, and the plot list agrees
    pd.DataFrame({"time_s": t, "iterations": np.full(t.size, np.nan)}).to_parquet(d / "cooperation.parquet")
    none = figures(write_report([d], tmp_path / "r3.html").read_text())
    assert "run0-cooperation" not in none and plot_names([load_run(d)]) == list(none)


def test_comparison_of_several_runs(runs, tmp_path):
    a, b = tmp_path / "soft", tmp_path / "hard"
    shutil.copytree(runs["normal"], a)
    shutil.copytree(runs["pipe17_break"], b)
    add_states(a, soft=True)
    add_states(b, soft=False)
    kb = json.loads((b / "kpis.json").read_text())
    kb["constant_dosing"] = {"in_band_fraction_overall": 0.5, "chlorine_injected_kg":
                             kb["chlorine_injected_kg"] / 2}
    (b / "kpis.json").write_text(json.dumps(kb))
    result = CliRunner().invoke(app, ["report", str(a), str(b), str(runs["normal"]),
                                      "--out", str(tmp_path / "cmp.html")])
    assert result.exit_code == 0, result.output
    html = (tmp_path / "cmp.html").read_text()
    figs = figures(html)
    names = list(figs)
    assert names[:4] == ["compare-in-band", "compare-chlorine", "compare-difference",
                         "compare-omega"]
    assert {"run0-states", "run1-states", "run2-map"} <= set(names)
    assert "run2-states" not in names
    for f in figs.values():
        valid(f)
    cmp = html.split('<section class="headline" id="comparison">')[1].split("</section>")[0]
    for label in ("soft", "hard", "normal"):
        assert f"<td>{label}</td>" in cmp
    table_html, more = cmp.split('<details class="more">')
    assert table_html.count("<tr>") == 4 and more.count("<tr>") == 4  # header + three runs
    assert "<th>wall time (s)</th>" in more and "<th>wall s</th>" not in table_html
    # a headline, and each run's constant dosing next to it (table and sentence)
    shares = [percent(json.loads((d / "kpis.json").read_text())["in_band_fraction_overall"])
              for d in (a, b, runs["normal"])]
    assert '<p class="lede">' in cmp
    assert ((f"All runs hold the band {shares[0]}" if len(set(shares)) == 1
             else "holds the band best") in cmp)
    assert "<th>constant dosing</th>" in cmp and "<th>chlorine vs constant</th>" in cmp
    assert "<td>+100 %</td>" in cmp and "<td class=\"n\">50.0 %</td>" in cmp
    assert "hard: " in cmp and "vs 50.0 % with constant dosing" in cmp
    # the difference plot: each later run minus the first, per node, in mg/L
    ra, rb = load_run(a), load_run(b)
    diff = figs["compare-difference"]
    node = ra.monitored[0]
    tr = next(t for t in diff["data"] if t["name"] == f"node {node}" and t["legendgroup"] == "hard")
    want = rb.chlorine.column(node) - ra.chlorine.column(node)
    assert np.allclose(np.array(tr["y"], float), want, atol=1e-4)
    assert "mg/L" in diff["layout"]["yaxis"]["title"]["text"]
    # chlorine and ω per node / zone through a menu: one button per node
    menu = figs["compare-chlorine"]["layout"]["updatemenus"][0]["buttons"]
    assert [m["label"] for m in menu] == [f"node {n}" for n in ra.monitored]
    assert sum(menu[1]["args"][0]["visible"]) == 3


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
    the map's legend, and the monitored nodes are filled by their in-band share class."""
    from dwqc_cli.results.report_map import network_map, share_color

    run = load_run(runs["pipe17_break"])
    fig = valid(network_map(run))
    labels = [t.get("name") for t in fig["data"] if t.get("showlegend", True)]
    assert "faulted link" in labels
    assert any(lab.startswith("critical pipe") for lab in labels)
    assert any(lab.startswith("booster controlling no monitored node") for lab in labels)
    assert {f"zone of booster {b}" for b in ("2", "5", "10", "14", "20")} <= set(labels)
    share = run.kpis["in_band_fraction"]
    seen = {}
    for t in fig["data"]:
        if (t.get("name") or "").startswith("monitored"):
            for node in t["text"]:
                seen[node] = t["marker"]["color"]
    assert seen == {n: share_color(share[n]) for n in run.monitored}
    assert share_color(0.5) == "#c1121f" and share_color(0.95) == "#f4a261"
    assert share_color(0.99) == share_color(1.0) == "#2b9348"
    # one trace per link kind whatever the network's size; the faulted link named on the map
    pipes = trace(fig, "pipes")
    assert pipes["x"].count(None) == sum(1 for k in run.network.link_types if k == "pipe") - 2
    marks = [t for t in fig["data"] if t.get("legendgroup") == "faulted link"
             and t.get("showlegend") is False]
    assert marks[0]["text"] == ["pipe17"] and marks[0]["hovertext"] == ["link 17: fault pipe17"]
    assert fig["layout"]["yaxis"]["scaleanchor"] == "x"          # one aspect ratio


def test_chlorine_figure_draws_every_step_against_the_band(runs):
    """One chlorine trace per monitored node with every time step, the band shaded exactly
    over the band and the tightened band a safety zone inside it, the fault window over
    10-12 h, the uncontrolled run one legend entry (hidden until clicked)."""
    from dwqc_cli.results.report_plots import chlorine_figure

    run = load_run(runs["pipe17_break"])
    fig = valid(chlorine_figure(run))
    n = len(run.chlorine.t_h)
    share = run.kpis["in_band_fraction"]
    for k, node in enumerate(run.monitored):
        tr = fig["data"][k]
        assert tr["name"] == f"node {node} ({percent(share[node])})"
        assert len(tr["x"]) == n and tr["y"] == pytest.approx(
            list(np.round(run.chlorine.column(node), 4)), abs=1e-9)
    base = [t for t in fig["data"] if t["legendgroup"] == "uncontrolled"]
    assert len(base) == len(run.monitored) and all(t["visible"] == "legendonly" for t in base)
    assert sum(t["showlegend"] for t in base) == 1
    lo, hi = run.band[run.monitored[0]]
    shapes = fig["layout"]["shapes"]
    band = [sh for sh in shapes if sh.get("name") == "band"]
    assert [(b["y0"], b["y1"]) for b in band] == [(lo, hi)]
    tight = sorted(sh["y0"] for sh in shapes if sh.get("legendgroup") == "tightened band")
    assert tight == pytest.approx([lo + run.safety_zone, hi - run.safety_zone])
    faults = [sh for sh in shapes if sh.get("legendgroup") == "fault"]
    assert [(f["x0"], f["x1"]) for f in faults] == [(ms(10), ms(12))]
    lo_y, hi_y = fig["layout"]["yaxis"]["range"]
    assert lo_y < lo and hi_y > hi


def test_fault_zoom_shows_the_hours_around_the_fault(runs, tmp_path):
    """A 2 h fault gets its own panel from 1 h before to 2 h after the repair: chlorine,
    boosters and ω per zone on one clock axis, switching events as lines; soft and hard
    switching differ in the ω drawn there."""
    from dwqc_cli.results.report_plots import fault_zoom

    omegas = {}
    for soft in (True, False):
        d = tmp_path / f"zoom{soft}"
        shutil.copytree(runs["pipe17_break"], d)
        add_states(d, soft=soft)
        run = load_run(d)
        fig = valid(fault_zoom(run, run.faults[0]))
        lay = fig["layout"]
        assert lay["xaxis"]["range"] == [ms(9), ms(12)]        # the run ends at 12 h
        assert {"yaxis", "yaxis2", "yaxis3"} <= set(lay) and lay["xaxis"]["anchor"] == "y3"
        node = fig["data"][0]
        assert node["x"][0] == ms(9) and node["x"][-1] == ms(12)
        assert len([t for t in fig["data"] if t.get("yaxis") == "y2"]) == len(run.boosters)
        om = trace(fig, "ω zone B")
        omegas[soft] = om["y"]
        lines = [sh for sh in lay["shapes"] if sh.get("legendgroup") == "switch"]
        assert [sh["x0"] for sh in lines] == [ms(10), ms(12)]
    assert omegas[True] != omegas[False]
    assert sorted(set(omegas[True])) == [0.0, 1.0] or len(set(omegas[True])) > 2


def test_booster_figure_draws_bounds_and_steps(runs):
    from dwqc_cli.results.report_plots import booster_figure

    run = load_run(runs["pipe17_break"])
    fig = valid(booster_figure(run))
    b = run.injection.ids[0]
    tr = fig["data"][0]
    assert tr["name"].startswith(f"booster {b}") and tr["line"]["shape"] == "hv"
    assert len(tr["y"]) == len(run.injection.t_h)
    lo, hi, _ = run.bounds[b]
    bounds = sorted(sh["y0"] for sh in fig["layout"]["shapes"] if sh.get("legendgroup") == "bounds")
    assert bounds == [lo, hi]


HOSTILE = '</script><script>alert(1)</script><b>x</b>&amp;"\u2028'


def test_hostile_ids_stay_text_in_the_page_and_in_the_plots(runs, tmp_path):
    """Node, booster and fault ids and the run's label come from the user's files: they are
    escaped in the HTML and in every figure's JSON (no script, no markup, no entity)."""
    from dataclasses import replace

    from dwqc_cli.results.report import render_html
    from dwqc_cli.results.report_data import Series

    run = load_run(runs["pipe17_break"])
    old = run.monitored[0]
    ids = (HOSTILE,) + run.monitored[1:]
    run.chlorine = Series(run.chlorine.t_h, ids, run.chlorine.values)
    run.measured = None
    run.band = {HOSTILE if k == old else k: v for k, v in run.band.items()}
    run.kpis = {**run.kpis, "in_band_fraction": {HOSTILE if k == old else k: v
                                                 for k, v in run.kpis["in_band_fraction"].items()}}
    run.faults = [replace(run.faults[0], id=HOSTILE)]
    run.label = HOSTILE
    html = render_html([run])
    assert html.count("<script") == 2 + 1 + len(figures(html))     # plotly, init, config, figs
    assert "alert(1)</script>" not in html and "<b>x</b>" not in html.split("<script>")[0]
    figs = figures(html)
    chl = figs["run0-chlorine"]
    assert chl["data"][0]["name"].startswith("node &lt;/script&gt;&lt;script&gt;alert(1)")
    assert "&amp;amp;" in chl["data"][0]["name"]
    notes = [a["text"] for a in chl["layout"]["annotations"]]
    assert any(t.startswith("&lt;/script&gt;") for t in notes)


def test_the_report_does_not_import_matplotlib_or_plotly():
    """The report draws with plotly.js from the plotly package's file; neither matplotlib nor
    the plotly Python package is imported by the report or the simulate / report commands."""
    code = ("import sys, dwqc_cli.results.report, dwqc_cli.results.report_map, dwqc_cli.cli; "
            "from dwqc_cli.results.report_plotly import plotly_js; plotly_js(); "
            "print('matplotlib' in sys.modules, 'plotly' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False"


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
