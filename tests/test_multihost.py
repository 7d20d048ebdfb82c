"""A run across two hosts: the world in one network namespace, the agents in another."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers import Child, platoon_argv, short_scenario
from netns import TwoHosts, make_two_hosts, unavailable_reason

from platoon.protocol.scenario import load_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.inprocess import run_in_process

_REASON = unavailable_reason()
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"multi-host test skipped: {_REASON}")


@pytest.fixture
def hosts() -> Iterator[TwoHosts]:
    pair = make_two_hosts()
    try:
        yield pair
    finally:
        pair.close()


def test_world_and_agents_on_different_hosts(tmp_path: Path, hosts: TwoHosts) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 5.0)
    endpoint = f"tcp/{hosts.addr_a}:7447"
    out = tmp_path / "world"
    world = Child(
        hosts.exec_argv(
            hosts.a,
            platoon_argv(
                "world", str(path), "--listen", endpoint, "--run", "mh", "--out", str(out)
            ),
        )
    )
    agents: list[Child] = []
    try:
        world.wait_line(": ready", 60)
        # No scenario file on the agents' host: they fetch it from the world.
        agents = [
            Child(
                hosts.exec_argv(hosts.b, platoon_argv("agent", "--robot", r, "--connect", endpoint))
            )
            for r in ("leader", "f1", "f2")
        ]
        assert world.wait(240) == 0, world.err
        for a in agents:
            assert a.wait(60) == 0, a.err
    finally:
        for c in (world, *agents):
            c.kill()
    report = json.loads((out / "world.json").read_text())
    assert set(report["agents"]) == {"leader", "f1", "f2"}
    assert report["bus"]["deadline_misses"] == {}
    # Across hosts the lockstep run is still bit-identical to the in-process reference.
    ref = run_in_process(load_scenario(path)).trajectory
    got = Trajectory.load(out / "trajectory.npz")
    assert (got.state == ref.state).all()


def test_agent_cannot_reach_the_world_from_an_isolated_host(
    tmp_path: Path, hosts: TwoHosts
) -> None:
    # Nothing listens on host b: the agent must fail with a one-line bus error, not hang
    # (after its --connect-timeout, shortened from the default 10 s).
    res = Child(
        hosts.exec_argv(
            hosts.a,
            platoon_argv(
                "agent",
                "--robot",
                "f1",
                "--connect",
                f"tcp/{hosts.addr_b}:7447",
                "--connect-timeout",
                "1",
            ),
        )
    )
    try:
        assert res.wait(60) == 6
    finally:
        res.kill()
    assert any("bus:" in line for line in res.err), res.err
