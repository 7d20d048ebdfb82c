"""Closed-loop runs of the paper's scenarios: the theory's guarantees hold, runs are
deterministic, and robots' noise streams are independent."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from helpers import scenario

from platoon.protocol.scenario import Scenario
from platoon.tools.inprocess import run_in_process
from platoon.tools.runner import summarise_in_process


def _summary(scn: Scenario) -> dict[str, Any]:
    return summarise_in_process(run_in_process(scn))


def _check(summary: dict[str, Any], name: str, robot: str) -> dict[str, Any]:
    found = [c for c in summary["checks"] if c["name"] == name and c["robot"] == robot]
    assert len(found) == 1, f"expected one {name} check for {robot}, got {found}"
    return found[0]


def _no_failed_guarantee(summary: dict[str, Any]) -> None:
    failed = [c for c in summary["checks"] if c["kind"] == "guarantee" and c["passed"] is False]
    assert not failed, failed
    assert summary["passed"]


# (scenario, noise-free?, checks that must apply and pass)
PAPER_CASES = [
    pytest.param(
        "paper-4.1-single-printed",
        False,
        [("gain_certified", "leader"), ("feedback_bound", "leader")],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-4.1-single-designed",
        True,
        [("feedback_bound", "leader"), ("decay", "leader")],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-5.1-formation-case1-printed",
        False,
        [("feedback_bound", "leader"), ("gain_certified", "f1")],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-5.1-formation-case1-designed",
        True,
        [("feedback_bound", "leader"), ("decay", "leader")],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-5.2-formation-case2-printed",
        False,
        [("noise_bound", "leader"), ("noise_bound", "f1"), ("noise_bound", "f2")],
    ),
    pytest.param("paper-5.2-formation-case2-printed", True, [("decay", "leader")]),
    pytest.param(
        "paper-5.2-formation-case2-designed",
        False,
        [("noise_bound", "leader"), ("noise_bound", "f1"), ("noise_bound", "f2")],
    ),
    pytest.param("paper-5.2-formation-case2-designed", True, [("decay", "leader")]),
]


@pytest.mark.parametrize(("name", "noise_free", "expected"), PAPER_CASES)
def test_paper_guarantees_hold_in_closed_loop(
    name: str, noise_free: bool, expected: list[tuple[str, str]]
) -> None:
    scn = scenario(name).with_overrides(noise_free=noise_free)
    summary = _summary(scn)
    _no_failed_guarantee(summary)
    for check_name, robot in expected:
        c = _check(summary, check_name, robot)
        assert c["passed"] is True, c
        if c["limit"] is not None and c["value"] is not None:
            assert c["value"] <= c["limit"]


@pytest.mark.long
def test_follower_decay_with_offset_feedforward() -> None:
    # With feed-forward the offset term phi vanishes, so Theorem 4 applies to f1 too.
    base = scenario("paper-5.1-formation-case1-designed").with_overrides(noise_free=True)
    robots = tuple(
        r.model_copy(update={"feedforward": True}) if not r.is_leader else r for r in base.robots
    )
    scn = base.model_copy(update={"robots": robots})
    summary = _summary(scn)
    _no_failed_guarantee(summary)
    assert _check(summary, "decay", "f1")["passed"] is True
    assert _check(summary, "assumption2", "f1")["passed"] is True


def _short(scn: Scenario, duration: float) -> Scenario:
    return scn.model_copy(update={"sim": scn.sim.model_copy(update={"duration": duration})})


def test_same_seed_is_bit_identical_and_seed_matters() -> None:
    scn = _short(scenario("paper-5.2-formation-case2-printed"), 5.0)
    a = run_in_process(scn).trajectory
    b = run_in_process(scn).trajectory
    assert a.equal(b)
    c = run_in_process(scn.with_overrides(seed=scn.sim.seed + 1)).trajectory
    assert not np.array_equal(a.state, c.state)


def test_changing_one_design_leaves_other_robots_unchanged() -> None:
    scn = _short(scenario("paper-5.2-formation-case2-printed"), 5.0)
    f2 = scn.robot("f2")
    new_design = f2.design.model_copy(
        update={"K": ((-1.0, 0.0, -1.5, 0.0), (0.0, -1.0, 0.0, -1.5)), "alpha": None, "b": None}
    )
    robots = tuple(
        r.model_copy(update={"design": new_design}) if r.id == "f2" else r for r in scn.robots
    )
    changed = scn.model_copy(update={"robots": robots})
    a = run_in_process(scn).trajectory
    b = run_in_process(changed).trajectory
    for rid in ("leader", "f1"):
        i = a.column(rid)
        assert np.array_equal(a.state[:, i], b.state[:, i])
        assert np.array_equal(a.u[:, i], b.u[:, i])
    j = a.column("f2")
    assert not np.array_equal(a.state[:, j], b.state[:, j])


def test_summary_has_the_documented_fields() -> None:
    summary = _summary(_short(scenario("paper-5.2-formation-case2-printed"), 2.0))
    for key in ("scenario", "seed", "mode", "ticks", "sim_time", "wall_time", "robots", "checks"):
        assert key in summary
    assert summary["mode"] == "in-process"
    assert summary["ticks"] == 200
    for rid, r in summary["robots"].items():
        for key in (
            "role",
            "follows",
            "K",
            "design",
            "final_position_error",
            "final_velocity_error",
            "steady_state_position_error",
            "max_feedback_norm",
            "eta",
            "noise_bound",
            "saturations",
        ):
            assert key in r, (rid, key)
        assert np.array(r["K"]).shape == (2, 4)
    for c in summary["checks"]:
        assert set(c) >= {"name", "robot", "passed", "value", "limit"}
