"""Open a generated report in headless Chromium (Debian's ``chromium``) over the DevTools
protocol (``--remote-debugging-pipe``): every plot must have decoded, the page must log no
console errors, exceptions, CSP violations or failed loads, and a full-page screenshot is saved
as an artifact (``$DWQC_ARTIFACTS`` or ``runs/test-artifacts/``)."""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from dwqc_cli import api
from dwqc_cli.results.report import csp, write_report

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


def _open(cdp, page: Path) -> str:
    """A 1400 x 1000 tab with ``page`` loaded; its session id."""
    target = cdp.call("Target.createTarget", {"url": "about:blank"})["targetId"]
    s = cdp.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
    for domain in ("Page", "Runtime", "Log"):
        cdp.call(f"{domain}.enable", session=s)
    cdp.call("Emulation.setDeviceMetricsOverride",
             {"width": 1400, "height": 1000, "deviceScaleFactor": 1, "mobile": False}, session=s)
    cdp.call("Page.navigate", {"url": page.resolve().as_uri()}, session=s)
    cdp.wait_event("Page.loadEventFired")
    return s


def test_report_renders_in_headless_chromium(tmp_path):
    runs = []
    for base, hours in (("pipe17_break", 12), ("sensor11_bias", 16)):
        res = api.simulate(short_scenario(tmp_path, base, base, hours), tmp_path / "runs" / base,
                           report=False)
        runs.append(res.run_dir)
    add_states(runs[0], soft=True)
    add_states(runs[1], soft=False)
    page = write_report(runs, tmp_path / "report.html")
    expected = ["compare-in-band", "compare-chlorine", "compare-omega",
                "run0-map", "run0-chlorine", "run0-boosters", "run0-states",
                "run1-map", "run1-chlorine", "run1-boosters", "run1-states"]

    cdp = DevTools(tmp_path / "chromium-profile")
    try:
        s = _open(cdp, page)
        state = cdp.call("Runtime.evaluate", {"returnByValue": True, "expression": """
            JSON.stringify({
              plots: Array.from(document.querySelectorAll('img[data-plot]')).map(i => ({
                name: i.dataset.plot, ok: i.complete && i.naturalWidth > 100 && i.naturalHeight > 100,
                shown: i.getBoundingClientRect().width > 100})),
              declared: document.querySelector('meta[name=dwqc-plots]').content.split(' '),
              tables: document.querySelectorAll('table').length,
              height: document.documentElement.scrollHeight})"""}, session=s)
        info = json.loads(state["result"]["value"])
        first = cdp.call("Page.captureScreenshot", {"format": "png"}, session=s)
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

    assert [p["name"] for p in info["plots"]] == expected == info["declared"]
    assert all(p["ok"] and p["shown"] for p in info["plots"]), info["plots"]
    assert info["tables"] >= 9
    assert problems(cdp.events) == []
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 100_000
    assert info["height"] > 5000  # the whole page, not one screen


def _first_screen(page: Path, profile: Path) -> tuple[bytes, dict[str, Any], list[str]]:
    """The first screen (1400 x 1000) of ``page`` as PNG, where the headline sits, problems."""
    cdp = DevTools(profile)
    try:
        s = _open(cdp, page)
        state = cdp.call("Runtime.evaluate", {"returnByValue": True, "expression": """
            JSON.stringify((() => {
              const h = document.querySelector('section.headline').getBoundingClientRect();
              const cards = document.querySelectorAll('section.headline .card').length;
              return {top: h.top, bottom: h.bottom, cards: cards,
                      text: document.querySelector('section.headline').innerText};
            })())"""}, session=s)
        shot = cdp.call("Page.captureScreenshot", {"format": "png"}, session=s)
        cdp.drain(0.3)
    finally:
        cdp.close()
    return base64.b64decode(shot["data"]), json.loads(state["result"]["value"]), problems(cdp.events)


def test_first_screen_tells_the_story(tmp_path):
    """A single run's report opens on its headline: the result against the uncontrolled
    baseline and the fault timeline fit the first screen; the screenshot is an artifact."""
    res = api.simulate(short_scenario(tmp_path, "pipe17_break", "pipe17_break", 14),
                       tmp_path / "runs" / "pipe17_break")
    png, head, errs = _first_screen(res.run_dir / "report.html", tmp_path / "profile")
    (artifacts_dir() / "report_pipe17_first_screen.png").write_bytes(png)
    assert errs == []
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 30_000
    assert head["top"] < 200 and head["bottom"] <= 1000, head
    assert head["cards"] >= 4
    assert "without control" in head["text"] and "10:00" in head["text"]
    assert "fault pipe17 starts" in head["text"]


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
