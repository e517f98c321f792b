"""Open the reports in headless Chromium and check that every image loaded and nothing logged an error.

Chromium is driven over its DevTools protocol on a pipe (``--remote-debugging-pipe``: commands go in on
file descriptor 3, answers and events come back on 4, each a JSON message ending in a NUL byte), so no
Python package beyond the standard library is needed. Screenshots go to ``tests/output/``.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from test_report import dot_image, fake_calibration, fake_scan, fake_segment_scan
from test_report_calibration import with_images

from reconstruct.output.report import write_calibration_report, write_scan_report

OUTPUT = Path(__file__).resolve().parent / "output" / "report_browser"
#: --enable-unsafe-swiftshader: WebGL in software (the scan report's 3D view) without a GPU
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-unsafe-swiftshader", "--remote-debugging-pipe"]
#: seconds to wait for one DevTools answer; Chromium starts in 1-3 s here, a loaded CI box may be slower
TIMEOUT_S = 60.0
#: true when every <img> of the page finished loading with a decoded picture
IMAGES_LOADED_JS = ("JSON.stringify({n: document.images.length, broken: Array.from(document.images)"
                    ".filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.getAttribute('src'))})")


def chromium_path():
    return shutil.which("chromium") or shutil.which("chromium-browser")


class DevToolsPipe:
    """A headless Chromium and its DevTools protocol over a pair of pipes."""

    def __init__(self, chromium: str, profile: Path):
        self._log = tempfile.TemporaryFile()  # the browser's stderr: a file never blocks it as a pipe can
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # the browser expects the pipes on descriptors 3 (commands) and 4 (answers). Copy both first
        # so neither is overwritten should a pipe already sit on 3 or 4; dup2 makes the copies on 3
        # and 4 inheritable, every other descriptor of ours is not (PEP 446).
        def pipes_on_3_and_4():
            commands, answers = os.dup(to_browser_r), os.dup(from_browser_w)
            os.dup2(commands, 3)
            os.dup2(answers, 4)

        self.proc = subprocess.Popen(
            [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
            preexec_fn=pipes_on_3_and_4, close_fds=False, start_new_session=True,
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._log)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict] = []

    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self._from_browser], [], [], max(left, 0))
            if not ready:
                raise TimeoutError("Chromium did not answer over DevTools in time")
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise RuntimeError(f"Chromium closed the DevTools pipe: {self.stderr_tail()}")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def stderr_tail(self, n_chars: int = 2000) -> str:
        """The end of what the browser wrote on stderr."""
        self._log.seek(0)
        return self._log.read().decode(errors="replace")[-n_chars:]

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        """Send one command and return its result; events that arrive meanwhile are kept."""
        self._next_id += 1
        msg = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_browser, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + TIMEOUT_S
        while True:
            answer = self._read_message(deadline)
            if answer.get("id") == self._next_id:
                if "error" in answer:
                    raise RuntimeError(f"DevTools {method} failed: {answer['error']}")
                return answer.get("result", {})
            self.events.append(answer)

    def wait_for(self, method: str, session: str) -> dict:
        """Wait for an event of the session (or return one already received)."""
        deadline = time.monotonic() + TIMEOUT_S
        while True:
            for e in self.events:
                if e.get("method") == method and e.get("sessionId") == session:
                    return e
            self.events.append(self._read_message(deadline))

    def close(self):
        try:
            self.send("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            # the browser and its helpers form the process group this test started
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        os.close(self._to_browser)
        os.close(self._from_browser)
        self._log.close()


#: the 3D view drew: one plotly plot with its traces and a WebGL canvas
PLOTLY_DRAWN_JS = ("(() => { const gd = document.querySelector('.js-plotly-plot'); return JSON.stringify({"
                   "plots: document.querySelectorAll('.js-plotly-plot').length, traces: gd && gd._fullData "
                   "? gd._fullData.map(t => t.type) : [], canvases: document.querySelectorAll('canvas')"
                   ".length}); })()")


def load_page(url: str, screenshot: Path, size=(1200, 2000), expression: str | None = None) -> dict:
    """Open ``url`` in a fresh headless Chromium, wait for the load event, and report.

    Returns
    -------
    dict with ``images`` (number of <img>), ``broken`` (src of images that did not load),
    ``errors`` (console errors, uncaught exceptions, failed loads) and ``value`` (the JSON of
    ``expression`` evaluated a second after the load, for pages that draw after it); the
    screenshot of the ``size`` viewport (top of the page) is written to ``screenshot``.
    """
    chromium = chromium_path()
    with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        browser = DevToolsPipe(chromium, Path(profile))
        try:
            target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = browser.send("Target.attachToTarget",
                                   {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Page", "Runtime", "Log", "Network"):
                browser.send(f"{domain}.enable", session=session)
            browser.send("Emulation.setDeviceMetricsOverride",
                         {"width": size[0], "height": size[1], "deviceScaleFactor": 1,
                          "mobile": False}, session=session)
            browser.send("Page.navigate", {"url": url}, session=session)
            browser.wait_for("Page.loadEventFired", session)
            state = json.loads(browser.send("Runtime.evaluate", {"expression": IMAGES_LOADED_JS,
                                                                 "returnByValue": True},
                                            session=session)["result"]["value"])
            value = None
            if expression is not None:
                time.sleep(1.0)      # plotly draws on the next animation frames
                value = json.loads(browser.send("Runtime.evaluate", {"expression": expression,
                                                                     "returnByValue": True},
                                                session=session)["result"]["value"])
            shot = browser.send("Page.captureScreenshot", {"format": "png"}, session=session)
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            screenshot.write_bytes(base64.b64decode(shot["data"]))
        finally:
            browser.close()
    errors = []
    for e in browser.events:
        p = e.get("params", {})
        if e.get("method") == "Runtime.exceptionThrown":
            errors.append("exception: " + p["exceptionDetails"].get("text", ""))
        elif e.get("method") == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            errors.append("console: " + " ".join(str(a.get("value", a.get("description", "")))
                                                 for a in p.get("args", [])))
        elif e.get("method") == "Log.entryAdded" and p["entry"].get("level") == "error":
            errors.append("log: " + p["entry"].get("text", "") + " " + p["entry"].get("url", ""))
        elif e.get("method") == "Network.loadingFailed":
            errors.append("network: " + p.get("errorText", ""))
    return {"images": state["n"], "broken": state["broken"], "errors": errors, "value": value}


needs_chromium = pytest.mark.skipif(
    chromium_path() is None,
    reason="chromium not found on PATH (the Makefile's test setup installs Debian's chromium)")


@needs_chromium
def test_checker_sees_broken_images_and_console_errors(tmp_path):
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html><head><link rel="icon" href="data:,"></head><body>'
                    '<img src="missing.png"><script>console.error("boom")</script></body></html>')
    seen = load_page(page.as_uri(), OUTPUT.parent / "report_browser_negative_control.png", size=(400, 300))
    assert seen["images"] == 1 and seen["broken"] == ["missing.png"]
    assert any("boom" in e for e in seen["errors"])
    assert any("ERR_FILE_NOT_FOUND" in e for e in seen["errors"])


@needs_chromium
def test_reports_open_cleanly_in_headless_chromium():
    """The calibration, scan and segment-scan reports (synthetic results) load every image without
    a console error."""
    if OUTPUT.exists():
        shutil.rmtree(OUTPUT)
    OUTPUT.mkdir(parents=True)
    calib, obs, truth = fake_calibration()
    image = dot_image(OUTPUT / "frame0.png", obs, 0)
    (OUTPUT / "images").mkdir()
    every_image = with_images(OUTPUT / "images", calib, obs)  # one overlay thumbnail per image
    scan, scan_obs, segments, centres, scan_truth = fake_scan()
    lines = fake_segment_scan()
    pages = {
        "calibration": write_calibration_report(OUTPUT / "calibration", every_image, obs, truth, image),
        "scan": write_scan_report(OUTPUT / "scan", scan, scan_obs, segments, centres, scan_truth),
        "segments": write_scan_report(OUTPUT / "segments", *lines[:2], *lines[3:],
                                      segment_observations=lines[2]),
    }
    for name, html_path in pages.items():
        figures = json.loads((html_path.parent / "report.json").read_text())["figures"]
        # an <img> per PNG figure and per gallery thumbnail (an .html figure is an iframe)
        n_figures = sum(len(f["items"]) if "items" in f else f["file"].endswith(".png") for f in figures)
        seen = load_page(html_path.as_uri(), OUTPUT / f"{name}_screenshot.png")
        assert seen["images"] == n_figures, name
        assert seen["broken"] == [], name
        assert seen["errors"] == [], name
        assert (OUTPUT / f"{name}_screenshot.png").stat().st_size > 10_000  # a real picture


@needs_chromium
def test_scan_3d_view_draws_offline(tmp_path):
    """The scan report's 3D view (plotly inlined, no network) loads without a console error and
    draws its points and surface with WebGL: red points appear in the screenshot."""
    import cv2
    import numpy as np

    scan, obs, segments, centres, truth = fake_scan()
    xyz = np.array([p["xyz"] for p in scan["points"]])
    colours = np.tile([230, 30, 30], (len(xyz), 1))
    surface = (xyz[:4], np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]), None)
    html_path = write_scan_report(tmp_path / "rep", dict(scan, camera_source="calib.json"), obs,
                                  point_colours=colours, surface=surface)
    shot = OUTPUT.parent / "report_browser_view3d.png"
    seen = load_page((html_path.parent / "view3d.html").as_uri(), shot, size=(900, 700),
                     expression=PLOTLY_DRAWN_JS)
    assert seen["errors"] == []
    assert seen["value"]["plots"] == 1 and seen["value"]["canvases"] > 0
    assert seen["value"]["traces"] == ["mesh3d", "scatter3d", "scatter3d", "scatter3d"]
    img = cv2.imread(str(shot))
    red = np.sum((img[..., 2] > 180) & (img[..., 1] < 90) & (img[..., 0] < 90))
    assert red > 30, "no red points drawn"
    # and the report page itself frames the view (its own images load as before)
    page = load_page(html_path.as_uri(), tmp_path / "page.png")
    assert page["errors"] == [] and page["broken"] == []
