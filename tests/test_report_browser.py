"""``report.html`` in a real headless browser: Debian's chromium over the DevTools protocol.

The report of a real in-process run (figures included) is opened in ``chromium
--headless=new``, driven over the Chrome DevTools Protocol with a real WebSocket client
(``websockets``): the page must load without a console error, an uncaught exception or an
error log entry, show the summary's verdict and every robot, and render a screenshot that
is not blank. In CI (``CI`` set) a missing chromium fails the test; ``.ci/run`` installs it.
"""

from __future__ import annotations

import base64
import io
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import psutil
import pytest
from helpers import short_scenario
from websockets.sync.client import ClientConnection, connect

#: Wall seconds for the whole browser session (start, load, checks, screenshot).
BROWSER_BUDGET_S = 20.0

_LISTENING = re.compile(r"DevTools listening on (ws://\S+)")


def _chromium() -> str:
    exe = shutil.which("chromium")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed: .ci/run installs it (apt-get install chromium)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    return exe


class _Browser:
    """A headless chromium in its own process group, and its DevTools WebSocket URL."""

    def __init__(self, exe: str, profile: Path, deadline: float) -> None:
        self.proc = subprocess.Popen(
            [
                exe,
                "--headless=new",
                "--no-sandbox",
                "--remote-debugging-port=0",
                f"--user-data-dir={profile}",
                "--disable-gpu",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-crash-reporter",
                "--window-size=1200,1600",
                "about:blank",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        threading.Thread(target=self._read, daemon=True).start()
        self.url = self._wait_url(deadline)

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put(None)

    def _wait_url(self, deadline: float) -> str:
        """The ``ws://`` URL from chromium's "DevTools listening on" line on stderr."""
        seen: list[str] = []
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                raise AssertionError(f"chromium exited before listening: {''.join(seen)[-2000:]}")
            seen.append(line)
            m = _LISTENING.search(line)
            if m:
                return m.group(1)
        raise AssertionError(f"chromium did not listen in time: {''.join(seen)[-2000:]}")

    def stop(self) -> None:
        """Kill the whole process group and every descendant; wait until all are gone."""
        try:
            family = [psutil.Process(self.proc.pid), *psutil.Process(self.proc.pid).children(True)]
        except psutil.NoSuchProcess:
            family = []
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        for p in family:
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
        self.proc.wait(timeout=10)
        _, alive = psutil.wait_procs(family, timeout=10)
        assert not alive, f"chromium processes survived SIGKILL: {alive}"


class _DevTools:
    """Commands and events over one DevTools WebSocket, with a flattened page session."""

    def __init__(self, ws: ClientConnection, deadline: float) -> None:
        self.ws = ws
        self.deadline = deadline
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def _left(self) -> float:
        left = self.deadline - time.monotonic()
        if left <= 0:
            raise AssertionError("the browser session ran out of time")
        return left

    def _recv(self) -> dict[str, Any]:
        message: dict[str, Any] = json.loads(self.ws.recv(timeout=self._left()))
        return message

    def call(self, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        msg: dict[str, Any] = {"id": self.next_id, "method": method, "params": params}
        if session is not None:
            msg["sessionId"] = session
        self.ws.send(json.dumps(msg))
        while True:
            reply = self._recv()
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise AssertionError(f"{method}: {reply['error']}")
                result: dict[str, Any] = reply.get("result", {})
                return result
            if "method" in reply:
                self.events.append(reply)

    def wait_event(self, method: str, session: str) -> dict[str, Any]:
        while True:
            for ev in self.events:
                if ev["method"] == method and ev.get("sessionId") == session:
                    return ev
            reply = self._recv()
            if "method" in reply:
                self.events.append(reply)


def _errors(events: list[dict[str, Any]]) -> list[str]:
    """Console errors, uncaught exceptions and error log entries among the page's events."""
    found = []
    for ev in events:
        method, p = ev["method"], ev.get("params", {})
        if method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            found.append(f"console.{p['type']}: {p.get('args')}")
        elif method == "Runtime.exceptionThrown":
            found.append(f"exception: {p.get('exceptionDetails')}")
        elif method == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            found.append(f"log: {p['entry'].get('text')} {p['entry'].get('url', '')}")
    return found


def _load(dt: _DevTools, url: str) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """Open ``url`` in a new page; its evaluated content, a screenshot, and its errors."""
    target = dt.call("Target.createTarget", url="about:blank")["targetId"]
    session = dt.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
    for domain in ("Runtime", "Log", "Page"):
        dt.call(f"{domain}.enable", session)
    dt.call("Page.navigate", session, url=url)
    dt.wait_event("Page.loadEventFired", session)
    shown = dt.call(
        "Runtime.evaluate",
        session,
        expression="JSON.stringify({verdict: document.getElementById('verdict-text')"
        ".textContent, text: document.body.innerText, svgs: "
        "document.querySelectorAll('svg').length})",
        returnByValue=True,
    )
    shot = dt.call("Page.captureScreenshot", session, format="png")
    # Whatever the page logged up to now: after it loaded and ran its script.
    return shown, shot, _errors([e for e in dt.events if e.get("sessionId") == session])


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real in-process run of case 2 (3 s), with its figures and report.html."""
    from platoon.tools.runner import execute

    tmp = tmp_path_factory.mktemp("report-browser")
    path = short_scenario(tmp, "paper-5.2-formation-case2-printed", 3.0)
    execute(path, out_dir=tmp / "out", seed=None, noise_free=False, plots=True)
    return tmp / "out"


@pytest.mark.timeout(120)
def test_report_loads_cleanly_and_shows_the_verdict_and_every_robot(
    report_dir: Path, tmp_path: Path
) -> None:
    from PIL import Image

    exe = _chromium()
    summary = json.loads((report_dir / "summary.json").read_text())
    page = (report_dir / "report.html").resolve()
    deadline = time.monotonic() + BROWSER_BUDGET_S
    browser = _Browser(exe, tmp_path / "profile", deadline)
    try:
        # Screenshots are megabytes of base64: no frame limit. Loopback: no proxy.
        with connect(browser.url, max_size=None, proxy=None, open_timeout=10) as ws:
            dt = _DevTools(ws, deadline)
            # First a page with planted errors: the error collection must see them.
            planted = tmp_path / "planted.html"
            planted.write_text(
                "<!DOCTYPE html><html><body><p id='verdict-text'>x</p><script>"
                "console.error('planted error'); throw new Error('planted throw');"
                "</script></body></html>"
            )
            _, _, planted_errors = _load(dt, planted.as_uri())
            shown, shot, errors = _load(dt, page.as_uri())
    finally:
        browser.stop()

    assert any("planted error" in e for e in planted_errors), planted_errors
    assert any("planted throw" in e for e in planted_errors), planted_errors
    assert not errors, errors
    seen = json.loads(shown["result"]["value"])
    assert seen["verdict"] == summary["verdict"]
    assert seen["text"].lstrip().startswith(summary["verdict"])  # the verdict comes first
    for robot in summary["robots"]:
        assert re.search(rf"\b{re.escape(robot)}\b", seen["text"]), robot
    # The paths figure, one figure per robot and the timeline, all inline SVG.
    assert seen["svgs"] >= len(summary["robots"]) + 1
    image = Image.open(io.BytesIO(base64.b64decode(shot["data"]))).convert("RGB")
    assert image.width >= 800 and image.height >= 600
    colours = image.getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 16, "the screenshot has a handful of colours"
    white = next((n for n, c in colours if c == (255, 255, 255)), 0)
    assert white < 0.97 * image.width * image.height, "the screenshot is almost all white"
