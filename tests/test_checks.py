"""The guarantee checks can fail: tampered trajectories must be caught.

A check that cannot fail proves nothing; each test below takes a real run, breaks the
property the check guards, and expects ``passed is False``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from helpers import scenario

from platoon.protocol.scenario import Scenario
from platoon.tools.inprocess import RunResult, run_in_process
from platoon.tools.report.summary import DesignInfo, checks_for_robot
from platoon.tools.runner import summarise_in_process


def _short(scn: Scenario, duration: float) -> Scenario:
    return scn.model_copy(update={"sim": scn.sim.model_copy(update={"duration": duration})})


@pytest.fixture(scope="module")
def case2_run() -> RunResult:
    return run_in_process(_short(scenario("paper-5.2-formation-case2-printed"), 20.0))


@pytest.fixture(scope="module")
def case2_noise_free_run() -> RunResult:
    return run_in_process(
        _short(scenario("paper-5.2-formation-case2-printed").with_overrides(noise_free=True), 20.0)
    )


@pytest.fixture(scope="module")
def case41_run() -> RunResult:
    return run_in_process(_short(scenario("paper-4.1-single-designed"), 20.0))


def _info(run: RunResult, robot: str) -> DesignInfo:
    c = run.controllers[robot].design
    return DesignInfo(method=c.method, K=c.K, P=c.P, certificate=c.certificate.to_dict())


def _by_name(checks: list[Any], name: str) -> Any:
    (found,) = [c for c in checks if c.name == name]
    return found


def test_feedback_bound_catches_a_large_feedback(case41_run: RunResult) -> None:
    traj = case41_run.trajectory
    ok = _by_name(
        checks_for_robot(case41_run.scenario, traj, "leader", _info(case41_run, "leader")),
        "feedback_bound",
    )
    assert ok.passed is True
    saved = traj.error.copy()
    try:
        traj.error[traj.ticks // 2, 0, :2] += 200.0  # ||K e|| jumps far above eta mid-run
        bad = _by_name(
            checks_for_robot(case41_run.scenario, traj, "leader", _info(case41_run, "leader")),
            "feedback_bound",
        )
    finally:
        traj.error[:] = saved
    assert bad.passed is False and bad.value > bad.limit


def test_noise_bound_catches_a_steady_state_offset(case2_run: RunResult) -> None:
    traj = case2_run.trajectory
    info = _info(case2_run, "leader")
    ok = _by_name(checks_for_robot(case2_run.scenario, traj, "leader", info), "noise_bound")
    assert ok.passed is True
    saved = traj.error.copy()
    try:
        traj.error[-5:, 0, 0] += 1.0
        bad = _by_name(checks_for_robot(case2_run.scenario, traj, "leader", info), "noise_bound")
    finally:
        traj.error[:] = saved
    assert bad.passed is False


def test_decay_catches_slow_convergence(case2_noise_free_run: RunResult) -> None:
    run = case2_noise_free_run
    traj = run.trajectory
    info = _info(run, "leader")
    ok = _by_name(checks_for_robot(run.scenario, traj, "leader", info), "decay")
    assert ok.passed is True
    saved = traj.error.copy()
    try:
        # Hold the error at its t0 value: no decay at all.
        traj.error[1:, 0, :] = traj.error[1, 0, :]
        bad = _by_name(checks_for_robot(run.scenario, traj, "leader", info), "decay")
    finally:
        traj.error[:] = saved
    assert bad.passed is False


def test_uncertified_gain_fails_the_run() -> None:
    # The §5.2 gain with Theorem 2's parameters does not certify (theory.md §5).
    scn = _short(scenario("paper-5.2-formation-case2-printed"), 2.0)
    robots = tuple(
        r.model_copy(
            update={
                "design": r.design.model_copy(
                    update={"b": None, "eta": 0.04, "mu1": 4.0, "mu2": 0.3}
                )
            }
        )
        for r in scn.robots
    )
    summary = summarise_in_process(run_in_process(scn.model_copy(update={"robots": robots})))
    assert summary["passed"] is False
    assert "gain_certified:leader" in summary["failed_checks"]


def test_assumption2_reports_violation_without_failing(case2_run: RunResult) -> None:
    summary = summarise_in_process(case2_run)
    a2 = [c for c in summary["checks"] if c["name"] == "assumption2"]
    assert a2 and all(c["kind"] == "assumption" for c in a2)
    # The leader accelerates from rest far harder than sigma = 0.05 at the start.
    assert any(c["passed"] is False for c in a2)
    assert np.isfinite([c["value"] for c in a2]).all()
