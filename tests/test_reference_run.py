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
    return summarise_in_process(run_in_process(scn)).to_dict()


def _check(summary: dict[str, Any], name: str, robot: str) -> dict[str, Any]:
    found = [c for c in summary["checks"] if c["name"] == name and c["robot"] == robot]
    assert len(found) == 1, f"expected one {name} check for {robot}, got {found}"
    return found[0]


def _passed(summary: dict[str, Any]) -> None:
    assert summary["verdict"] == "PASSED", (summary["failed_checks"], summary["not_verified"])
    assert summary["passed"] and not summary["failed_checks"] and not summary["not_verified"]
    for c in summary["checks"]:
        assert c["status"] == "passed", c
        if c["value"] is not None and c["limit"] is not None:
            assert c["value"] <= c["limit"], c


# (scenario, noise-free?, checks that must be among those evaluated, with their coverage)
PAPER_CASES = [
    pytest.param(
        "paper-4.1-single-printed",
        False,
        [
            ("certificate", "leader"),
            ("conformance", "leader"),
            ("lyapunov", "leader"),
            ("feedback_bound", "leader"),
            ("input_bound", "leader"),
        ],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-4.1-single-designed",
        True,
        [("lyapunov", "leader"), ("plant", "leader"), ("feedback_bound", "leader")],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-5.1-formation-case1-printed",
        False,
        [("lyapunov", "f1"), ("feedback_bound", "f1"), ("input_bound", "f1")],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-5.1-formation-case1-designed",
        True,
        [("lyapunov", "f1"), ("conformance", "f1"), ("input_bound", "f1")],
        marks=pytest.mark.long,
    ),
    pytest.param(
        "paper-5.2-formation-case2-printed",
        False,
        [
            ("noise_bound", "leader"),
            ("noise_bound", "f1"),
            ("noise_bound", "f2"),
            ("lyapunov", "f2"),
        ],
    ),
    pytest.param("paper-5.2-formation-case2-printed", True, [("lyapunov", "f2")]),
    pytest.param(
        "paper-5.2-formation-case2-designed",
        False,
        [("noise_bound", "leader"), ("noise_bound", "f1"), ("noise_bound", "f2")],
    ),
    pytest.param("paper-5.2-formation-case2-designed", True, [("lyapunov", "f2")]),
    pytest.param("chain-10-lemniscate", False, [("noise_bound", "f9"), ("lyapunov", "f9")]),
]


@pytest.mark.parametrize(("name", "noise_free", "expected"), PAPER_CASES)
def test_paper_guarantees_hold_in_closed_loop(
    name: str, noise_free: bool, expected: list[tuple[str, str]]
) -> None:
    scn = scenario(name).with_overrides(noise_free=noise_free)
    summary = _summary(scn)
    _passed(summary)
    for check_name, robot in expected:
        c = _check(summary, check_name, robot)
        assert c["coverage"] >= 0.5, c
    # Followers are checked through the formation change, not only after it (the offsets
    # of §5.1 and §5.2 move for about 20 s).
    for rid, r in summary["robots"].items():
        if r["role"] == "follower":
            assert r["hypotheses"]["windows"][0][0] < 10.0, (rid, r["hypotheses"])


@pytest.mark.long
def test_follower_checks_with_offset_feedforward() -> None:
    # With feed-forward the offset term phi vanishes from the bound.
    base = scenario("paper-5.1-formation-case1-designed").with_overrides(noise_free=True)
    robots = tuple(
        r.model_copy(update={"feedforward": True}) if not r.is_leader else r for r in base.robots
    )
    # The scenario's requirements are for its own law (feed-forward drives past 0.3 m/s).
    scn = base.model_copy(update={"robots": robots, "requirements": ()})
    summary = _summary(scn)
    _passed(summary)
    assert "offset term" not in _check(summary, "lyapunov", "f1")["note"]
    assert summary["robots"]["f1"]["assumption2"]["held_fraction"] > 0.9


def test_chain_at_the_papers_sigma_is_not_verified_and_its_errors_grow() -> None:
    # sigma = 0.05 (the paper's): Assumption 2 fails for most of the run down the chain.
    base = scenario("chain-10-lemniscate")
    robots = tuple(
        r if r.is_leader else r.model_copy(update={"sigma": 0.05, "rho": 0.001})
        for r in base.robots
    )
    summary = _summary(base.model_copy(update={"robots": robots}))
    # The theorems' checks cannot be evaluated on enough of the run; the task's requirements
    # (every robot within 6 cm of its predecessor's offset after 60 s, no two robots within
    # 0.3 m) fail outright.
    assert summary["verdict"] == "FAILED", summary["failed_checks"]
    assert summary["failed_checks"] == ["requirement:tracking", "requirement:no-collision"]
    assert any(
        "assumption2" in why or "evaluated on only" in why for why in summary["not_verified"]
    )
    links = summary["string"]["links"]
    assert [ln["robot"] for ln in links] == [f"f{i}" for i in range(1, 10)]
    assert links[-1]["peak_error"] > 2.0 * links[0]["peak_error"]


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
    for key in (
        "scenario",
        "seed",
        "mode",
        "ticks",
        "sim_time",
        "wall_time",
        "robots",
        "checks",
        "verdict",
        "passed",
        "failed_checks",
        "not_verified",
        "checks_evaluated",
        "string",
    ):
        assert key in summary
    assert summary["verdict"] in ("PASSED", "FAILED", "NOT VERIFIED")
    assert summary["passed"] == (summary["verdict"] == "PASSED")
    assert [ln["robot"] for ln in summary["string"]["links"]] == ["f1", "f2"]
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
            "assumption2",
            "hypotheses",
        ):
            assert key in r, (rid, key)
        assert set(r["hypotheses"]) == {"coverage", "failed_steps", "windows", "window_count"}
        assert np.array(r["K"]).shape == (2, 4)
    for c in summary["checks"]:
        assert set(c) >= {"name", "robot", "status", "passed", "value", "limit", "coverage", "at"}
        assert c["status"] in ("passed", "failed", "not evaluated")
        assert 0.0 <= c["coverage"] <= 1.0
