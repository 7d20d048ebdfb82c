"""The world's step contract and its sensor model."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from platoon.protocol.errors import StepContractError
from platoon.protocol.messages import Command
from platoon.protocol.scenario import Scenario, load_scenario
from platoon.world.world import Status, World

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.fixture
def case2() -> Scenario:
    return load_scenario(SCENARIOS / "paper-5.2-formation-case2-printed.toml")


def _zero_commands(world: World) -> dict[str, Command]:
    return {
        rid: Command(k=world.k, robot=rid, a=0.0, omega=0.0, u=(0.0, 0.0), u_fb=(0.0, 0.0))
        for rid in world.robot_ids
    }


def test_contract_order_is_enforced(case2: Scenario) -> None:
    world = World(case2)
    with pytest.raises(StepContractError, match="before measure"):
        world.step(_zero_commands(world))
    world.measure()
    with pytest.raises(StepContractError, match="already measured"):
        world.measure()
    status = world.step(_zero_commands(world))
    assert status.status is Status.RUNNING and status.k == 1


def test_finished_world_refuses_to_step() -> None:
    scn = load_scenario(SCENARIOS / "paper-5.2-formation-case2-printed.toml")
    scn = scn.model_copy(update={"sim": scn.sim.model_copy(update={"duration": 0.03})})
    world = World(scn)
    for _ in range(scn.ticks):
        world.measure()
        status = world.step(_zero_commands(world))
    assert status.status is Status.FINISHED
    with pytest.raises(StepContractError, match="finished"):
        world.measure()


@pytest.mark.parametrize(
    "bad",
    [
        lambda k: None,
        lambda k: Command(k=k + 1, robot="f1", a=0.0, omega=0.0, u=(0.0, 0.0), u_fb=(0.0, 0.0)),
        lambda k: Command(k=k, robot="f2", a=0.0, omega=0.0, u=(0.0, 0.0), u_fb=(0.0, 0.0)),
        lambda k: Command(k=k, robot="f1", a=math.nan, omega=0.0, u=(0.0, 0.0), u_fb=(0.0, 0.0)),
        lambda k: Command(k=k, robot="f1", a=0.0, omega=math.inf, u=(0.0, 0.0), u_fb=(0.0, 0.0)),
    ],
)
def test_bad_command_fails_the_step_and_is_not_integrated(case2: Scenario, bad) -> None:
    world = World(case2)
    before = world.state
    world.measure()
    cmds = _zero_commands(world)
    replacement = bad(world.k)
    if replacement is None:
        del cmds["f1"]
    else:
        cmds["f1"] = replacement
    status = world.step(cmds)
    assert status.status is Status.FAILED
    assert "f1" in status.message
    assert np.array_equal(world.state, before)
    with pytest.raises(StepContractError, match="failed"):
        world.measure()


def test_measurements_are_relative_for_followers(case2: Scenario) -> None:
    world = World(case2.with_overrides(noise_free=True))
    meas = {m.robot: m for m in world.measure()}
    s = world.state
    assert meas["leader"].pos == (s[0, 0], s[0, 1])
    assert meas["f1"].pos == pytest.approx((s[1, 0] - s[0, 0], s[1, 1] - s[0, 1]))
    assert meas["f2"].pos == pytest.approx((s[2, 0] - s[1, 0], s[2, 1] - s[1, 1]))


def _noise(scn: Scenario, ticks: int) -> dict[str, np.ndarray]:
    """Per-robot measurement noise over ``ticks`` ticks with the robots held still."""
    world = World(scn)
    clean = World(scn.with_overrides(noise_free=True))
    out: dict[str, list[list[float]]] = {rid: [] for rid in world.robot_ids}
    for _ in range(ticks):
        for m, c in zip(world.measure(), clean.measure(), strict=True):
            out[m.robot].append(
                [m.pos[0] - c.pos[0], m.pos[1] - c.pos[1], m.vel[0] - c.vel[0], m.vel[1] - c.vel[1]]
            )
        world.step(_zero_commands(world))
        clean.step(_zero_commands(clean))
    return {rid: np.array(v) for rid, v in out.items()}


def test_noise_is_seeded_bounded_and_independent(case2: Scenario) -> None:
    a = _noise(case2, 50)
    b = _noise(case2, 50)
    for rid in a:
        assert np.array_equal(a[rid], b[rid])
        pos, vel = a[rid][:, :2], a[rid][:, 2:]
        assert pos.min() >= 0.0 and pos.max() <= 2e-5 + 1e-12
        assert vel.min() >= 0.0 and vel.max() <= 1e-3 + 1e-12
    assert not np.array_equal(a["f1"], a["f2"])
    other_seed = _noise(case2.with_overrides(seed=8), 50)
    assert not np.array_equal(a["f1"], other_seed["f1"])


def test_adding_a_robot_leaves_other_robots_noise_unchanged(case2: Scenario) -> None:
    text = (
        case2.text
        + """
[[robot]]
id = "f3"
follows = "f2"
start = { x = 0.0, y = -3.0, theta = 0.0, v = 0.0 }
offset = { kind = "constant", value = [0.0, -1.0] }
design = { method = "gain", K = [[-1.0, 0.0, -1.5, 0.0], [0.0, -1.0, 0.0, -1.5]] }
"""
    )
    from platoon.protocol.scenario import parse_scenario

    bigger = parse_scenario(text, "bigger.toml")
    a = _noise(case2, 30)
    b = _noise(bigger, 30)
    for rid in a:
        assert np.array_equal(a[rid], b[rid])
