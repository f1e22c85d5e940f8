"""Open a generated report in headless Chromium (Debian's ``chromium``) over the DevTools
protocol (``--remote-debugging-pipe``) at 1280 x 800: the first screen tells the result, its
constant-dosing comparison and its chlorine cost without solver terms; every Plotly figure drew
(its SVG, its traces, its axis titles) inside the page's width and answers a legend click and a
drag-zoom; the page logs no console errors, exceptions, CSP violations or failed loads.
Screenshots are saved as artifacts (``$DWQC_ARTIFACTS`` or ``runs/test-artifacts/``). Without
``/usr/bin/chromium`` (``.ci/install-chromium.sh`` installs it) the tests skip and say why."""

from __future__ import annotations

import base64
import json
import os
import re
import select
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from dwqc_cli import api
from dwqc_cli.results.report import csp, plot_names, write_report
from dwqc_cli.results.report_data import load_run

from test_report import ROOT, add_states, short_scenario

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = pytest.mark.skipif(
    not os.access(CHROMIUM, os.X_OK),
    reason=f"{CHROMIUM} not installed (run .ci/install-chromium.sh: apt-get install -y chromium)")


class DevTools:
    """A minimal Chrome DevTools Protocol client on fds 3/4 (NUL-separated JSON messages)."""

    def __init__(self, user_data_dir: Path):
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()

        def wire() -> None:  # in the child: chromium reads fd 3, writes fd 4
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)
            os.set_inheritable(3, True)
            os.set_inheritable(4, True)

        self.proc = subprocess.Popen(
            [CHROMIUM, *FLAGS, f"--user-data-dir={user_data_dir}", "--remote-debugging-pipe",
             "about:blank"], preexec_fn=wire, close_fds=False, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict[str, Any]] = []

    def _recv(self, timeout: float) -> dict[str, Any]:
        end = time.monotonic() + timeout
        while b"\0" not in self._buf:
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError("no message from chromium")
            ready, _, _ = select.select([self._r], [], [], left)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise EOFError("chromium closed the DevTools pipe")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 30.0) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        while True:
            m = self._recv(timeout)
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def wait_event(self, method: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not any(e.get("method") == method for e in self.events):
            self.events.append(self._recv(max(0.01, end - time.monotonic())))

    def drain(self, seconds: float) -> None:
        try:
            while True:
                self.events.append(self._recv(seconds))
        except TimeoutError:
            pass

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=5)
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        os.close(self._w)
        os.close(self._r)


def problems(events: list[dict[str, Any]]) -> list[str]:
    """Console errors, uncaught exceptions and error log entries (CSP, failed loads)."""
    out = []
    for e in events:
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append("console: " + " ".join(str(a.get("value", a.get("description")))
                                              for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            out.append("exception: " + json.dumps(p.get("exceptionDetails", {}))[:300])
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            out.append(f"log ({p['entry'].get('source')}): {p['entry'].get('text')}")
    return out


def artifacts_dir() -> Path:
    d = Path(os.environ.get("DWQC_ARTIFACTS", ROOT / "runs" / "test-artifacts"))
    d.mkdir(parents=True, exist_ok=True)
    return d


WIDTH, HEIGHT = 1280, 800
OWN = Path(__file__).resolve().parent / "own"
# words of the optimiser that a utility engineer should not meet on the first screen
JARGON = re.compile(r"feasib|\bQPs?\b|OSQP|slack|solver|iteration|KKT|Lagrang|dual", re.I)


def rule_scenario(tmp: Path, base: str, name: str, hours: int) -> Path:
    """:func:`short_scenario` run by a rule-based controller (tests/own/rule_controller.py, a
    ``type: python`` controller), so kpis.json has the constant-dosing comparison."""
    shutil.copy(OWN / "rule_controller.py", tmp / "rule_controller.py")
    p = short_scenario(tmp, base, name, hours)
    data = yaml.safe_load(p.read_text())
    data["controller"] = {"type": "python", "object": "rule_controller.py:LowestNodeRule",
                          "settings": {"step": 0.02}}
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _open(cdp, page: Path) -> str:
    """A 1280 x 800 tab with ``page`` loaded and every plot drawn; its session id."""
    target = cdp.call("Target.createTarget", {"url": "about:blank"})["targetId"]
    s = cdp.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
    for domain in ("Page", "Runtime", "Log"):
        cdp.call(f"{domain}.enable", session=s)
    cdp.call("Emulation.setDeviceMetricsOverride",
             {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
             session=s)
    cdp.call("Page.navigate", {"url": page.resolve().as_uri()}, session=s)
    cdp.wait_event("Page.loadEventFired")
    # two animation frames after the load: plotly.js has laid out every figure
    _eval(cdp, s, "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
    return s


def _eval(cdp, s: str, expression: str) -> Any:
    out = cdp.call("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                        "awaitPromise": True}, session=s)
    if "exceptionDetails" in out:
        raise AssertionError(out["exceptionDetails"])
    return out["result"].get("value")


VISIBLE_TEXT = """(() => {
  const w = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  const out = [];
  for (let n = w.nextNode(); n; n = w.nextNode()) {
    if (!n.textContent.trim() || n.parentElement.closest('script,style')) continue;
    const r = document.createRange(); r.selectNodeContents(n);
    const b = r.getBoundingClientRect();
    if (b.width > 0 && b.height > 0 && b.bottom > 0 && b.top < innerHeight) out.push(n.textContent.trim());
  }
  return out.join(' ');
})()"""

PLOTS = r"""Array.from(document.querySelectorAll('div.plot[data-plot]')).map(d => {
  const r = d.getBoundingClientRect();
  const titles = sel => Array.from(d.querySelectorAll(sel)).map(e => e.textContent);
  return {name: d.dataset.plot, drawn: d.classList.contains('js-plotly-plot') && !!d._fullLayout,
          svg: d.querySelectorAll('svg.main-svg').length,
          traces: d._fullData ? d._fullData.length : 0,
          paths: d.querySelectorAll('.scatterlayer .trace path.js-line, .scatterlayer .point').length,
          left: r.left, right: r.right, width: r.width, height: r.height,
          modebar: !!d.querySelector('.modebar'),
          axes: Object.keys(d._fullLayout).filter(k => /^[xy]axis\d*$/.test(k))
            .map(k => d._fullLayout[k]).filter(a => a.visible)
            .map(a => ({name: a._name, type: a.type, title: (a.title && a.title.text) || ''})),
          drawnTitles: titles('.g-xtitle, .g-ytitle, .g-y2title, .g-y3title').length};
})"""


def _click(cdp, s: str, x: float, y: float) -> None:
    for kind in ("mousePressed", "mouseReleased"):
        cdp.call("Input.dispatchMouseEvent", {"type": kind, "x": x, "y": y, "button": "left",
                                              "clickCount": 1}, session=s)


def _drag(cdp, s: str, x0: float, x1: float, y: float) -> None:
    cdp.call("Input.dispatchMouseEvent", {"type": "mouseMoved", "x": x0, "y": y}, session=s)
    cdp.call("Input.dispatchMouseEvent", {"type": "mousePressed", "x": x0, "y": y,
                                          "button": "left", "clickCount": 1}, session=s)
    for k in range(1, 11):
        cdp.call("Input.dispatchMouseEvent", {"type": "mouseMoved", "x": x0 + (x1 - x0) * k / 10,
                                              "y": y, "button": "left", "buttons": 1}, session=s)
    cdp.call("Input.dispatchMouseEvent", {"type": "mouseReleased", "x": x1, "y": y,
                                          "button": "left", "clickCount": 1}, session=s)


def _interact(cdp, s: str, name: str) -> dict[str, Any]:
    """Click the first node's legend entry of figure ``name`` and drag-zoom its x axis: what
    the figure's state says afterwards."""
    gd = f"document.getElementById('plot-{name}')"
    _eval(cdp, s, f"{gd}.scrollIntoView({{block: 'center'}})")
    pos = _eval(cdp, s, f"""(() => {{
      const gd = {gd};
      const items = Array.from(gd.querySelectorAll('.legend .traces'));
      const item = items.find(e => e.textContent.trim() === gd.data[0].name);
      const t = item.querySelector('.legendtoggle').getBoundingClientRect();
      const p = gd.querySelector('.nsewdrag').getBoundingClientRect();
      return {{lx: t.left + t.width / 2, ly: t.top + t.height / 2, x0: p.left + p.width * 0.3,
               x1: p.left + p.width * 0.6, y: p.top + p.height / 2,
               range: gd._fullLayout.xaxis.range.slice()}};
    }})()""")
    _click(cdp, s, pos["lx"], pos["ly"])
    _eval(cdp, s, "new Promise(r => setTimeout(r, 700))")     # past plotly's double-click wait
    _drag(cdp, s, pos["x0"], pos["x1"], pos["y"])
    _eval(cdp, s, "new Promise(r => setTimeout(r, 300))")
    after = _eval(cdp, s, f"({{visible: {gd}.data[0].visible, "
                          f"range: {gd}._fullLayout.xaxis.range.slice()}})")
    return {"before": pos["range"], **after}


def test_first_screen_tells_the_cost_story(tmp_path):
    """A single run's report at 1280 x 800: its first screen holds the in-band share, the
    constant-dosing comparison and the chlorine used against constant dosing (the headline
    sentence and the cards), the fault; no solver terms; nothing wider than the window."""
    res = api.simulate(rule_scenario(tmp_path, "pipe17_break", "pipe17_rule", 14),
                       tmp_path / "runs" / "pipe17_rule")
    kp = res.kpis
    cd = kp["constant_dosing"]
    cdp = DevTools(tmp_path / "profile")
    try:
        s = _open(cdp, res.run_dir / "report.html")
        text = _eval(cdp, s, VISIBLE_TEXT)
        wide = _eval(cdp, s, "document.documentElement.scrollWidth")
        shot = cdp.call("Page.captureScreenshot", {"format": "png"}, session=s)
        cdp.drain(0.3)
    finally:
        cdp.close()
    png = base64.b64decode(shot["data"])
    (artifacts_dir() / "report_first_screen_1280x800.png").write_bytes(png)
    assert problems(cdp.events) == []
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 30_000
    assert wide <= WIDTH
    from dwqc_cli.results.story import change_text, percent
    kg, ckg = kp["chlorine_injected_kg"], cd["chlorine_injected_kg"]
    story = (f"{percent(kp['in_band_fraction_overall'])} in band vs "
             f"{percent(cd['in_band_fraction_overall'])} with constant dosing, using {kg:.2f} kg "
             f"of chlorine vs {ckg:.2f} kg ({change_text(kg, ckg)})")
    assert story in text, text
    assert "in band with constant dosing" in text
    assert f"{kg:.2f} kg chlorine used; constant dosing {ckg:.2f} kg" in text
    assert "fault pipe17 starts" in text and "10:00" in text
    assert not JARGON.search(text), JARGON.search(text)


def test_report_plots_render_and_respond(tmp_path):
    """A comparison of two runs at 1280 x 800: every declared figure drew with plotly.js
    (SVG, traces, an axis title with its unit) inside the window's width; a legend click hides
    a node and a drag zooms; no console error anywhere on the page."""
    runs = []
    for base, hours in (("pipe17_break", 12), ("pipe14_leak", 16)):
        res = api.simulate(short_scenario(tmp_path, base, base, hours), tmp_path / "runs" / base,
                           report=False)
        runs.append(res.run_dir)
    add_states(runs[0], soft=True)
    add_states(runs[1], soft=False)
    t = np.arange(0, 12 * 3600 + 1, 300.0)
    pd.DataFrame({"time_s": t, "iterations": 1 + np.arange(t.size) % 4, "cost": 1.002 + 0 * t,
                  "cost_centralized": 1.0 + 0 * t}).to_parquet(runs[0] / "cooperation.parquet")
    page = write_report(runs, tmp_path / "report.html")
    expected = plot_names([load_run(d) for d in runs])
    assert {"compare-in-band", "compare-chlorine", "compare-difference", "compare-omega",
            "run0-chlorine", "run0-fault0", "run0-map", "run0-boosters", "run0-states",
            "run0-cooperation", "run1-chlorine", "run1-map", "run1-states"} <= set(expected)
    cdp = DevTools(tmp_path / "chromium-profile")
    try:
        s = _open(cdp, page)
        first = cdp.call("Page.captureScreenshot", {"format": "png"}, session=s)
        plots = _eval(cdp, s, PLOTS)
        declared = _eval(cdp, s, "document.querySelector('meta[name=dwqc-plots]').content")
        wide = _eval(cdp, s, "document.documentElement.scrollWidth")
        tables = _eval(cdp, s, "Array.from(document.querySelectorAll('table')).map(t => "
                               "t.getBoundingClientRect().right)")
        chl = _interact(cdp, s, "run0-chlorine")
        shot = cdp.call("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True},
                        session=s)
        cdp.drain(0.5)
    finally:
        cdp.close()
    png = base64.b64decode(shot["data"])
    art = artifacts_dir()
    (art / "report_screenshot.png").write_bytes(png)
    (art / "report_comparison_first_screen.png").write_bytes(base64.b64decode(first["data"]))
    shutil.copy(page, art / "report.html")

    assert problems(cdp.events) == []
    assert [p["name"] for p in plots] == expected == declared.split()
    for p in plots:
        assert p["drawn"] and p["svg"] >= 1 and p["traces"] >= 1 and p["paths"] >= 1, p
        assert p["modebar"] and p["height"] >= 200 and 0 <= p["left"] and p["right"] <= WIDTH, p
        # every axis drawn has a title: a quantity with its unit, time as hh:mm, categories
        # named (nodes, zones); the map's axes are hidden
        assert p["drawnTitles"] == len(p["axes"]), p
        for a in p["axes"]:
            unit = {"date": r"\(hh:mm\)", "category": r"\S"}.get(a["type"],
                                                                   r"\((mg/L|%|0\.\.1|count)")
            assert re.search(unit, a["title"]), (p["name"], a)
    assert {a["type"] for p in plots for a in p["axes"]} >= {"date", "linear", "category"}
    assert [a for p in plots if p["name"].endswith("map") for a in p["axes"]] == []
    assert wide <= WIDTH and len(tables) >= 9 and max(tables) <= WIDTH
    assert chl["visible"] == "legendonly"
    assert chl["range"] != chl["before"]
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 100_000


def test_console_errors_are_caught(tmp_path):
    """The check itself works: a page loading an external image logs a CSP error."""
    bad = tmp_path / "bad.html"
    bad.write_text(f'<!doctype html><html><head><meta http-equiv="Content-Security-Policy" '
                   f'content="{csp()}"></head><body><img src="http://127.0.0.1:9/x.png"></body></html>')
    cdp = DevTools(tmp_path / "profile")
    try:
        t = cdp.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        s = cdp.call("Target.attachToTarget", {"targetId": t, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            cdp.call(f"{domain}.enable", session=s)
        cdp.call("Page.navigate", {"url": bad.as_uri()}, session=s)
        cdp.wait_event("Page.loadEventFired")
        cdp.drain(0.3)
    finally:
        cdp.close()
    found = problems(cdp.events)
    assert found and "Content Security Policy" in found[0]
