"""``platoon check FILE.mcap``: the verdict from a session log alone (docs/verdicts.md).

It must agree with ``platoon run``'s own verdict on the same run, and give one for a run
made by hand: world, recorder and agents started one by one as separate processes.
"""

from __future__ import annotations

import json
from pathlib import Path

from helpers import SCENARIOS, Child, platoon_argv, reserve_endpoint, run_cli, short_scenario

from platoon.tools.inprocess import run_in_process
from platoon.tools.log.check import summarise_log
from platoon.tools.log.reader import open_log
from platoon.tools.log.session import load_run
from platoon.tools.runner import summarise_in_process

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


def test_check_of_a_session_recorded_by_hand(tmp_path: Path) -> None:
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
        children += [
            Child(platoon_argv("agent", "--robot", r, "--connect", endpoint, "--run", "hand"))
            for r in ("leader", "f1", "f2")
        ]
        assert world.wait(RUN_TIMEOUT_S) == 0, world.err
        for c in children[1:]:
            assert c.wait(RUN_TIMEOUT_S) == 0, c.err
    finally:
        for c in children:
            c.kill()
    res = run_cli("check", str(mcap), "-q")
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.startswith("PASSED: 12 of 12 guarantee checks evaluated, 12 held;")
    # The agents fetched the scenario from the world and ran in lockstep: the log's
    # verdict is the in-process reference's, check by check.
    ref = summarise_in_process(run_in_process(load_run(open_log(mcap)).scenario))
    logged = summarise_log(load_run(open_log(mcap)))
    assert logged["checks"] == ref["checks"] and logged["verdict"] == ref["verdict"] == "PASSED"


def test_check_of_a_missing_or_foreign_file_is_one_line(tmp_path: Path) -> None:
    for path, expected in ((tmp_path / "nope.mcap", "No such file"), (CASE2, "MCAP")):
        res = run_cli("check", str(path))
        assert res.returncode == 2
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith("platoon: error: check: ") and expected in line, line
