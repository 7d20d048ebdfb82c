"""``platoon check FILE.mcap``: the verdict from a session log alone (docs/verdicts.md).

It must agree with ``platoon run``'s own verdict on the same run, and give one for a run
made by hand: world, recorder and agents started one by one as separate processes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from helpers import SCENARIOS, Child, platoon_argv, reserve_endpoint, run_cli, short_scenario

from platoon.tools.inprocess import run_in_process
from platoon.tools.log.check import summarise_log
from platoon.tools.log.reader import open_log
from platoon.tools.log.session import load_run
from platoon.tools.runner import summarise_in_process
from platoon.tools.verdict.records import Check

RUN_TIMEOUT_S = 240
CASE2 = SCENARIOS / "paper-5.2-formation-case2-printed.toml"
#: Simulated seconds of the run by hand: half the shipped 60 s, and still long enough for
#: the verdict to be PASSED (at 20 s it is NOT VERIFIED: the leader's and f2's noise
#: bounds are evaluated on less than half of the run).
BY_HAND_S = 30.0


def test_check_agrees_with_the_runs_own_verdict(recorded_case2: Path, tmp_path: Path) -> None:
    run = json.loads((recorded_case2 / "summary.json").read_text())
    log = recorded_case2 / "session.mcap"
    res = run_cli("check", str(log), "--json", "-o", str(tmp_path / "s.json"))
    status = {"PASSED": 0, "FAILED": 1, "NOT VERIFIED": 8}[run["verdict"]]
    assert res.returncode == status, res.stderr
    (line,) = res.stdout.splitlines()
    got = json.loads(line)
    assert got == json.loads((tmp_path / "s.json").read_text())
    assert got["mode"] == "log" and got["verdict"] == run["verdict"]
    assert got["checks"] == run["checks"]
    assert got["not_verified"] == run["not_verified"]
    for rid, r in run["robots"].items():
        assert got["robots"][rid]["hypotheses"] == r["hypotheses"]
        assert got["robots"][rid]["saturations"] == r["saturations"]
    text = run_cli("check", str(log), "--allow-not-verified", "--allow-failed-checks")
    assert text.returncode == 0
    assert text.stdout.splitlines()[
        -1 - len(run["not_verified"]) - len(run["failed_checks"])
    ].startswith(run["verdict"] + ": ")


#: The leader agent written from docs/protocol.md alone (the paper's law (9)).
LEADER_AGENT = SCENARIOS.parent / "docs" / "examples" / "leader_agent.py"


def _session_by_hand(tmp_path: Path, leader: list[str] | None = None) -> Path:
    """World, recorder and three agents started one by one; ``leader``: the leader's own
    program (its arguments: robot, run, endpoint, scenario file) instead of our agent."""
    endpoint = reserve_endpoint()
    mcap = tmp_path / "by-hand.mcap"
    scenario = short_scenario(tmp_path, CASE2.stem, BY_HAND_S)
    world = Child(
        platoon_argv(
            "world",
            str(scenario),
            "--listen",
            endpoint,
            "--run",
            "hand",
            "--out",
            str(tmp_path / "w"),
            "--expect-recorder",
        )
    )
    children = [world]
    try:
        world.wait_line(": ready", 60)
        children.append(
            Child(platoon_argv("record", "--run", "hand", "-o", str(mcap), "--connect", endpoint))
        )
        for r in ("leader", "f1", "f2"):
            if r == "leader" and leader is not None:
                argv = [*leader, r, "hand", endpoint, str(scenario)]
            else:
                argv = platoon_argv("agent", "--robot", r, "--connect", endpoint, "--run", "hand")
            children.append(Child(argv))
        assert world.wait(RUN_TIMEOUT_S) == 0, world.err
        for c in children[1:]:
            assert c.wait(RUN_TIMEOUT_S) == 0, c.err
    finally:
        for c in children:
            c.kill()
    return mcap


def test_check_of_a_session_recorded_by_hand(tmp_path: Path) -> None:
    mcap = _session_by_hand(tmp_path)
    res = run_cli("check", str(mcap), "-q")
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.startswith("PASSED: 20 of 20 checks evaluated, 20 held;")
    # The agents fetched the scenario from the world and ran in lockstep: the log's
    # verdict is the in-process reference's, check by check.
    ref = summarise_in_process(run_in_process(load_run(open_log(mcap)).scenario))
    logged = summarise_log(load_run(open_log(mcap)))
    assert logged.checks == ref.checks and logged.verdict == ref.verdict == "PASSED"


def _same_but_notes(a: list[Check], b: list[Check]) -> bool:
    """The same checks, statuses, values, limits, coverage and times (notes aside)."""
    keys = ("name", "robot", "status", "value", "limit", "coverage", "at")
    return [tuple(getattr(c, k) for k in keys) for c in a] == [
        tuple(getattr(c, k) for k in keys) for c in b
    ]


def test_a_foreign_leader_written_from_the_protocol_gets_the_in_process_verdict(
    tmp_path: Path,
) -> None:
    mcap = _session_by_hand(tmp_path, [sys.executable, str(LEADER_AGENT)])
    logged = summarise_log(load_run(open_log(mcap)))
    ref = summarise_in_process(run_in_process(load_run(open_log(mcap)).scenario))
    assert logged.verdict == ref.verdict == "PASSED", logged.not_verified
    assert _same_but_notes(logged.checks, ref.checks)
    cert = logged.check("certificate", "leader")  # it published no P: the verdict found its own
    assert cert is not None and "own search" in cert.note


def test_a_foreign_leader_with_a_wrong_sign_is_failed(tmp_path: Path) -> None:
    # The case: a leader agent whose x feedback has the wrong sign, and no alpha in
    # its gains message. The robot is held to the scenario's design and the paper's law.
    bad = tmp_path / "leader_agent.py"
    text = LEADER_AGENT.read_text()
    assert text.count('m["pos"][0] - px') == 1
    bad.write_text(text.replace('m["pos"][0] - px', 'px - m["pos"][0]'))
    (tmp_path / "minimal_agent.py").write_text(
        (LEADER_AGENT.parent / "minimal_agent.py").read_text()
    )
    mcap = _session_by_hand(tmp_path, [sys.executable, str(bad)])
    res = run_cli("check", str(mcap), "-q")
    assert res.returncode == 1, res.stdout + res.stderr
    assert "  failed: conformance:leader: first violated at t = 0.00 s" in res.stdout


def test_check_of_a_missing_or_foreign_file_is_one_line(tmp_path: Path) -> None:
    for path, expected in ((tmp_path / "nope.mcap", "No such file"), (CASE2, "MCAP")):
        res = run_cli("check", str(path))
        assert res.returncode == 2
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith("platoon: error: check: ") and expected in line, line
