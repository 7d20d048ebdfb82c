"""``report.html`` (:mod:`platoon.tools.report.html`) and ``platoon report``.

The summaries are real: a short in-process run of case 2 (NOT VERIFIED: 2 s is too short
for its claims), edited where a test needs a verdict the run did not give (a FAILED check)
or a hostile string (``<script>`` in a note). The distributed run is the shared
``recorded_case2`` fixture's.
"""

from __future__ import annotations

import copy
import html
import json
import re
import shlex
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import run_cli, short_scenario

from platoon.protocol.scenario import load_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.report.html import REPORT_NAME, RunRecord, load_dir, render
from platoon.tools.runner import execute, verdict_lines
from platoon.tools.verdict.records import Summary
from platoon.tools.verdict.summary import reproduce_command

VERDICTS = ("PASSED", "FAILED", "NOT VERIFIED")


class _Text(HTMLParser):
    """The text a reader sees (not the title, scripts, styles or SVG), and every tag."""

    def __init__(self) -> None:
        super().__init__()
        self.text: list[str] = []
        self.tags: list[str] = []
        self._skip = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        if tag in ("script", "style", "svg", "title"):
            self._skip += 1

    def handle_endtag(self, tag: str) -> None:
        if tag in ("script", "style", "svg", "title"):
            self._skip -= 1

    def handle_data(self, data: str) -> None:
        if not self._skip:
            self.text.append(data)


def _parse(page: str) -> _Text:
    parser = _Text()
    parser.feed(page)
    parser.close()
    return parser


def _visible(page: str) -> str:
    return " ".join(" ".join(_parse(page).text).split())


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 2 s in-process run of case 2, without figures: its directory."""
    tmp = tmp_path_factory.mktemp("report-html")
    path = short_scenario(tmp, "paper-5.2-formation-case2-printed", 2.0)
    execute(path, out_dir=tmp / "out", seed=None, noise_free=False, plots=False)
    return tmp / "out"


def _record(run_dir: Path, summary: dict[str, Any] | None = None) -> RunRecord:
    rec = load_dir(run_dir)
    typed = rec.summary if summary is None else Summary.from_dict(summary)
    return RunRecord(typed, rec.trajectory)


def _failed(summary: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """``summary`` with one evaluated check turned into a failure, as ``decide`` marks one."""
    s = copy.deepcopy(summary)
    check = next(c for c in s["checks"] if c["status"] == "passed" and c["name"] == "lyapunov")
    check.update(status="failed", passed=False, value=2.5 * check["limit"], at=1.23)
    name = f"{check['name']}:{check['robot']}"
    s.update(verdict="FAILED", passed=False, failed_checks=[name])
    return s, name


def test_every_run_writes_its_report_beside_its_summary(short_run: Path) -> None:
    page = (short_run / REPORT_NAME).read_text()
    summary = json.loads((short_run / "summary.json").read_text())
    text = _visible(page)
    assert text.startswith(summary["verdict"])
    for robot in summary["robots"]:
        assert re.search(rf"\b{robot}\b", text), robot
    # Self-contained: no reference to anything outside the page.
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", page)
    assert "default-src 'none'" in page
    # Without figures (--no-plots) it says how to get them.
    assert "platoon report DIR" in text and "<svg" not in page
    # Nothing happened in this run: the timeline says so rather than showing nothing.
    assert "Nothing happened: no fault, no event" in text


def test_a_failed_check_is_the_first_thing_the_page_says(short_run: Path) -> None:
    summary, name = _failed(json.loads((short_run / "summary.json").read_text()))
    typed = Summary.from_dict(summary)
    page = render(_record(short_run, summary), verdict_lines(typed), figures=False)
    text = _visible(page)
    first = min((text.find(v), v) for v in VERDICTS if v in text)
    assert first == (0, "FAILED"), text[:200]
    verdict_part = text[: text.index("Checks")]
    assert f"failed: {name}" in verdict_part and "first at t = 1.23 s" in verdict_part
    assert "PASSED" not in text
    # Its row in the checks table says FAIL and when.
    check, robot = name.split(":")
    checks_part = text[text.index("Checks") : text.index("Robots")]
    assert f"FAIL {check} {robot}" in checks_part and "1.23 s" in checks_part


def test_not_verified_never_shows_passed(short_run: Path) -> None:
    summary = json.loads((short_run / "summary.json").read_text())
    assert summary["verdict"] == "NOT VERIFIED", "the 2 s run is expected to be NOT VERIFIED"
    page = render(_record(short_run), verdict_lines(Summary.from_dict(summary)), figures=False)
    text = _visible(page)
    assert text.startswith("NOT VERIFIED")
    assert "PASSED" not in page
    for why in summary["not_verified"]:
        assert html.escape(why) in page


def test_strings_from_the_run_are_escaped(short_run: Path) -> None:
    summary = json.loads((short_run / "summary.json").read_text())
    hostile = '<script>alert("pwned")</script><img src=x onerror=alert(1)>'
    summary["checks"][0]["note"] = hostile
    summary["scenario"] = f"case2 {hostile}"
    robot = next(iter(summary["robots"]))
    summary["robots"][f"{robot}<b>"] = summary["robots"].pop(robot)
    record = RunRecord(
        Summary.from_dict(summary),
        None,
        events=[{"k": 3, "kind": "policy", "robot": "f2", "detail": hostile}],
    )
    page = render(record, verdict_lines(Summary.from_dict(summary)), figures=False)
    parsed = _parse(page)
    assert parsed.tags.count("script") == 1  # the page's own, no other
    assert "img" not in parsed.tags and "b" not in parsed.tags
    assert html.escape(hostile) in page and hostile not in page
    assert hostile in _visible(page)  # shown as text, as written


def test_command_in_the_summary_runs_the_scenario_again(short_run: Path, tmp_path: Path) -> None:
    summary = json.loads((short_run / "summary.json").read_text())
    argv = shlex.split(summary["command"])
    assert argv[:2] == ["platoon", "run"] and "--in-process" in argv
    assert html.escape(summary["command"]) in (short_run / REPORT_NAME).read_text()
    again = tmp_path / "again"
    res = run_cli(*argv[1:], "--no-plots", "-q", "--allow-not-verified", "-o", str(again))
    assert res.returncode == 0, res.stderr
    first = Trajectory.load(short_run / "trajectory.npz")
    second = Trajectory.load(again / "trajectory.npz")
    for name in ("state", "cmd", "requested", "error"):
        assert np.array_equal(getattr(first, name), getattr(second, name), equal_nan=True), name
    assert json.loads((again / "summary.json").read_text())["command"] == summary["command"]


def test_a_command_is_given_only_when_it_gives_back_the_scenario(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 2.0)
    scn = load_scenario(path)
    run = shlex.split(
        reproduce_command(scn.with_overrides(seed=11, noise_free=True), "in-process", {}) or ""
    )
    assert run == ["platoon", "run", str(path), "--in-process", "--seed", "11", "--noise-free"]
    dist = reproduce_command(scn, "distributed", {"clock": "realtime", "policy": "brake"}) or ""
    assert shlex.split(dist)[-4:] == ["--clock", "realtime", "--policy", "brake"]
    # A scenario changed in Python after loading is not the file's: no command claims it is.
    assert reproduce_command(scn.model_copy(update={"name": "edited"}), "in-process", {}) is None
    assert (
        reproduce_command(scn, "log", {"log": "/x/session.mcap"}) == "platoon rerun /x/session.mcap"
    )


def test_a_distributed_run_reports_its_bus_events_and_counters(recorded_case2: Path) -> None:
    page = (recorded_case2 / REPORT_NAME).read_text()
    world = json.loads((recorded_case2 / "world.json").read_text())
    text = _visible(page)
    timeline = text[text.index("Timeline of faults and events") : text.index("Bus and loss")]
    for ev in world["events"]:
        assert ev["kind"] in timeline, ev
    assert "drop on cmd/f2" in timeline  # the fixture's scheduled fault
    assert "held" in timeline  # and the ticks the loss policy held because of it
    bus = text[text.index("Bus and loss") :]
    assert "deadline misses" in bus and "lockstep round trip" in bus
    assert "--clock lockstep" in text[text.index("Run it again") :]


def test_platoon_report_from_a_directory_and_from_a_log(
    recorded_case2: Path, tmp_path: Path
) -> None:
    out = tmp_path / "dir.html"
    res = run_cli("report", str(recorded_case2), "-o", str(out), "--json")
    assert res.returncode == 0, res.stderr
    (line,) = res.stdout.splitlines()
    result = json.loads(line)
    summary = json.loads((recorded_case2 / "summary.json").read_text())
    assert result["verdict"] == summary["verdict"] and result["figures"] is True
    assert result["robots"] == list(summary["robots"])
    page = out.read_text()
    assert page.count("<svg") >= len(summary["robots"]) + 2  # paths, robots, timeline

    log = recorded_case2 / "session.mcap"
    out = tmp_path / "log.html"
    res = run_cli("report", str(log), "-o", str(out), "--no-figures")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"wrote {out} ({summary['verdict']}, 3 robots)"
    checked = run_cli("check", str(log), "--json", "--allow-failed-checks")
    from_log = json.loads(checked.stdout)
    text = _visible(out.read_text())
    assert text.startswith(from_log["verdict"])
    timeline = text[text.index("Timeline of faults and events") : text.index("Bus and loss")]
    # From the log's own messages: the fault window as it opened and closed, the drops.
    assert "window start on cmd/f2" in timeline and "dropped ×" in timeline
    assert f"platoon rerun {log}" in text


def test_platoon_report_refuses_what_is_not_a_run(tmp_path: Path) -> None:
    res = run_cli("report", str(tmp_path))
    assert res.returncode == 2 and "no summary.json" in res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    res = run_cli("report", str(tmp_path / "missing"))
    assert res.returncode == 2 and "no such run directory or log" in res.stderr
