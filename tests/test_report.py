"""The HTML report: built from real (short) closed-loop runs, checked for content and
self-containment. The browser check is in test_report_browser.py."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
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
IMG = re.compile(r'<img data-plot="([^"]+)" alt="[^"]*" src="data:image/svg\+xml;base64,([^"]+)"')
SVG = "{http://www.w3.org/2000/svg}"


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


def parse_svg(data: bytes) -> ET.Element:
    """The figure's SVG root (a standalone, well-formed SVG document with a pixel size)."""
    root = ET.fromstring(data)
    assert root.tag == f"{SVG}svg"
    assert float(root.get("width")) > 300 and float(root.get("height")) > 100
    return root


def panel(root: ET.Element, k: int) -> tuple[ET.Element, tuple[float, float, float, float]]:
    """Panel ``k``'s clipped data group and its pixel box (left, top, width, height)."""
    clip = root.find(f".//{SVG}clipPath[@id='p{k}']/{SVG}rect")
    group = root.find(f".//{SVG}g[@clip-path='url(#p{k})']")
    assert clip is not None and group is not None
    return group, tuple(float(clip.get(a)) for a in ("x", "y", "width", "height"))


def y_scale(root: ET.Element, box: tuple[float, float, float, float]):
    """Pixel y -> data y of a panel, from its y tick labels (value text at the tick's y)."""
    left, top, _, height = box
    ticks = [(float(t.get("y")), float(t.text)) for t in root.iter(f"{SVG}text")
             if t.get("class") == "ytick" and top - 0.5 <= float(t.get("y")) <= top + height + 0.5
             and float(t.get("x")) < left]
    assert len(ticks) >= 2
    (p0, v0), (p1, v1) = ticks[0], ticks[-1]
    return lambda py: v0 + (py - p0) * (v1 - v0) / (p1 - p0)


def polyline_points(group: ET.Element, cls: str) -> int:
    return sum(len(p.get("points").split()) for p in group.iter(f"{SVG}polyline")
               if p.get("class") == cls)


def test_simulate_writes_a_self_contained_report(runs):
    html = (runs["pipe17_break"] / "report.html").read_text()
    imgs = images(html)
    assert list(imgs) == ["run0-map", "run0-chlorine", "run0-boosters"]
    for name, data in imgs.items():
        parse_svg(data)
        assert len(data) > 5000, name
        assert b"<script" not in data and b"href" not in data, name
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
    assert list(imgs)[-1] == "run0-cooperation"
    coop = parse_svg(imgs["run0-cooperation"])
    sweeps, _ = panel(coop, 0)
    assert polyline_points(sweeps, "sweeps") == 2 * t.size - 1          # a step line
    gap, _ = panel(coop, 1)
    assert polyline_points(gap, "gap") == t.size
    assert any(g.get("class") == "one-percent" for g in gap.iter(f"{SVG}line"))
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
    the map's legend, and the monitored nodes are filled by their in-band share class."""
    from dwqc_cli.results.report_map import (_layout, map_links, map_nodes, network_map,
                                             share_color, to_pixels)

    run = load_run(runs["pipe17_break"])
    px = to_pixels(_layout(run))
    links, link_keys = map_links(run, px, False)
    nodes, node_keys = map_nodes(run, px, False)
    labels = [k[3] for k in link_keys + node_keys]
    assert "faulted link" in labels
    assert any(lab.startswith("critical pipe") for lab in labels)
    assert any(lab.startswith("booster controlling no monitored node") for lab in labels)
    assert {f"zone of booster {b}" for b in ("2", "5", "10", "14", "20")} <= set(labels)
    root = parse_svg(network_map(run))
    fills = [c.get("fill") for c in root.iter(f"{SVG}circle") if c.get("class") == "monitored"]
    shares = [run.kpis["in_band_fraction"][n] for n in run.monitored]
    assert fills == [share_color(v) for v in shares]
    assert share_color(0.5) == "#c1121f" and share_color(0.95) == "#f4a261"
    assert share_color(0.99) == share_color(1.0) == "#2b9348"
    # one path per link kind, whatever the network's size; the colour scale is drawn
    paths = [p.get("class") for p in root.iter(f"{SVG}path") if (p.get("class") or "").startswith("links-")]
    assert len(paths) == len(set(paths)) and "links-pipe" in paths and "links-faulted" in paths
    assert len([r for r in root.iter(f"{SVG}rect") if r.get("class") == "scale"]) == 3
    texts = [t.text for t in root.iter(f"{SVG}text")]
    assert "≥ 99 %" in texts and "pipe17" in texts


def test_chlorine_figure_draws_every_step_against_the_band(runs):
    """One chlorine point per time step in each panel, the band rect spans exactly the band
    and the tightened band lines sit a safety zone inside it (read back through the panel's
    own y tick labels)."""
    from dwqc_cli.results.report_plots import chlorine_panels

    run = load_run(runs["pipe17_break"])
    root = parse_svg(chlorine_panels(run))
    n = len(run.chlorine.t_h)
    for k, node in enumerate(run.monitored):
        group, box = panel(root, k)
        assert polyline_points(group, "chlorine") == n, node
        assert polyline_points(group, "baseline") == len(run.baseline.chlorine.t_h), node
    group, box = panel(root, 0)
    to_mg = y_scale(root, box)
    lo, hi = run.band[run.monitored[0]]
    band = next(r for r in group.iter(f"{SVG}rect") if r.get("class") == "band")
    y, h = float(band.get("y")), float(band.get("height"))
    assert to_mg(y) == pytest.approx(hi, abs=2e-3) and to_mg(y + h) == pytest.approx(lo, abs=2e-3)
    tight = sorted(to_mg(float(line.get("y1"))) for line in group.iter(f"{SVG}line")
                   if line.get("class") == "tightened")
    assert tight == pytest.approx([lo + run.safety_zone, hi - run.safety_zone], abs=2e-3)
    faults = [r for r in group.iter(f"{SVG}rect") if r.get("class") == "fault"]
    assert len(faults) == 1
    # the fault window 10-12 h on a 0..12 h axis: the last sixth of the panel
    assert float(faults[0].get("width")) == pytest.approx(box[2] / 6, abs=0.2)
    texts = [t.text for t in root.iter(f"{SVG}text")]
    assert {"0", "6", "12"} <= {t.text for t in root.iter(f"{SVG}text") if t.get("class") == "xtick"}
    assert "tightened band" in texts and "fault window" in texts and "time (h)" in texts


def test_booster_figure_draws_bounds_and_steps(runs):
    from dwqc_cli.results.report_plots import booster_values

    run = load_run(runs["pipe17_break"])
    root = parse_svg(booster_values(run))
    group, box = panel(root, 0)
    b = run.injection.ids[0]
    assert polyline_points(group, "injection") == 2 * len(run.injection.t_h) - 1
    to_u = y_scale(root, box)
    lo, hi, _ = run.bounds[b]
    bounds = sorted(to_u(float(line.get("y1"))) for line in group.iter(f"{SVG}line")
                    if line.get("class") == "bound")
    assert bounds == pytest.approx([lo, hi], abs=2e-3)


def test_svg_text_is_escaped_and_ticks_are_nice():
    from dwqc_cli.results import svg

    ET.fromstring(svg.document(400, 200, [svg.text(1, 2, 'a <b> & "c"')], "x < y & z"))
    assert svg.nice_step(0.37) == 0.1 and svg.nice_step(7.0) == 2.0 and svg.nice_step(18.0) == 5.0
    assert svg.nice_ticks(0.17, 0.52) == pytest.approx([0.2, 0.3, 0.4, 0.5])
    assert [svg.tick_label(v, 0.1) for v in svg.nice_ticks(-0.05, 0.35)] == ["0", "0.1", "0.2", "0.3"]
    t, u = svg.step_xy([0.0, 1.0, 2.0], [5.0, 6.0, 7.0])
    assert t.tolist() == [0, 1, 1, 2, 2] and u.tolist() == [5, 5, 6, 6, 7]
    ax = svg.Axes(10, 10, 100, 50, 0.0, 10.0, 0.0, 1.0, "p0")
    line = svg.polyline(ax, [0, 1, 2, 3, 4], [0.1, np.nan, 0.3, 0.4, 0.5], "#000")
    assert line.count("<polyline") == 2                         # a gap at the NaN


def test_the_report_does_not_import_matplotlib():
    code = ("import sys, dwqc_cli.results.report, dwqc_cli.results.report_map; "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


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
