"""The distributed runtime with real processes and real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest
from helpers import (
    BusProbe,
    Child,
    launcher_argv,
    platoon_argv,
    reserve_endpoint,
    run_cli,
    short_scenario,
)

from platoon.protocol.scenario import load_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.inprocess import run_in_process
from platoon.tools.runner import summarise_in_process

#: Bound on one distributed run in these tests.
RUN_TIMEOUT_S = 240

#: Summary fields that measure wall time, so differ between any two runs.
_TIMING = {"solve_time_s"}


def _strip_timing(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _strip_timing(v) for k, v in x.items() if k not in _TIMING}
    if isinstance(x, list):
        return [_strip_timing(v) for v in x]
    return x


# Short runs of each paper case with gains the agents design, and the 10-robot chain.
# Printed gains take the same path once the agent has its K: the README's main job (§5.2,
# printed gains) runs in full, under attack, in tests/test_fuzz_world.py, and for 20 s in
# secure mode in tests/test_security.py.
# Agents forked from the template (the default) in all but one case, which starts each
# agent from scratch (`--agent-start exec`, as by hand).
LOCKSTEP_CASES = [
    ("paper-4.1-single-designed", 10.0, "fork"),
    ("paper-5.1-formation-case1-designed", 10.0, "exec"),
    ("paper-5.2-formation-case2-designed", 10.0, "fork"),
    ("chain-10-lemniscate", 5.0, "fork"),
]


@pytest.mark.parametrize(("name", "duration", "agent_start"), LOCKSTEP_CASES)
def test_lockstep_is_bit_identical_to_in_process(
    tmp_path: Path, name: str, duration: float, agent_start: str
) -> None:
    path = short_scenario(tmp_path, name, duration)
    out = tmp_path / "dist"
    res = run_cli(
        "run", "--allow-not-verified", str(path), "--out", str(out), "--no-plots", "-q",
        "--agent-start", agent_start,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    dist = json.loads((out / "summary.json").read_text())
    assert dist["mode"] == "distributed"
    assert dist["agent_start"] == agent_start
    ref_result = run_in_process(load_scenario(path))
    ref = summarise_in_process(ref_result).to_dict()
    got = Trajectory.load(out / "trajectory.npz")
    assert got.equal(ref_result.trajectory), "per-tick arrays differ from the in-process run"
    assert _strip_timing(dist["robots"]) == _strip_timing(ref["robots"])
    assert dist["checks"] == ref["checks"]
    assert dist["passed"] == ref["passed"]
    bus = dist["bus"]
    ticks = dist["ticks"]
    n = len(dist["robots"])
    meas = {k: v for k, v in bus["published"].items() if "/meas/" in k}
    cmds = {k: v for k, v in bus["received"].items() if "/cmd/" in k}
    assert len(meas) == n and set(meas.values()) == {ticks}
    assert len(cmds) == n and set(cmds.values()) == {ticks}
    assert bus["rejected"] == {} and bus["deadline_misses"] == {}
    assert set(dist["agents"]) == set(dist["robots"])
    assert dist["startup_to_tick0_s"] > 0


def test_realtime_paces_at_100_hz_with_three_robots(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 5.0)
    out = tmp_path / "rt"
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(path),
        "--out",
        str(out),
        "--clock",
        "realtime",
        "--no-plots",
        "-q",
        "--allow-failed-checks",
    )
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["clock"] == "realtime"
    assert s["realtime"]["ticks"] == 500
    # Realtime pacing cannot run ahead of the clock.
    assert s["wall_time"] >= 0.95 * s["sim_time"]
    for key in ("jitter_p50_s", "jitter_p99_s", "jitter_max_s"):
        assert s["realtime"][key] >= 0.0
    cmds = sum(v for k, v in s["bus"]["received"].items() if "/cmd/" in k)
    assert cmds > 0


def test_agent_that_fails_to_start_is_named(tmp_path: Path) -> None:
    gain = "K = [[-1.6724, 0.0, -0.7615, 0.0], [0.0, -1.6724, 0.0, -0.7615]], alpha = 0.04, b = 1.6"
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 2.0)
    text = path.read_text()
    # The second robot (f1) gets an infeasible input-bound design.
    first = text.index(gain)
    second = text.index(gain, first + 1)
    text = (
        text[:second]
        + 'method = "input-bound", alpha = 0.04, eta = 0.001, mu1 = 4, mu2 = 0.3'
        + text[second + len(gain) :]
    )
    text = text.replace('method = "gain", method = "input-bound"', 'method = "input-bound"')
    path.write_text(text)
    res = run_cli(
        "run", "--allow-not-verified", str(path), "--out", str(tmp_path / "o"), "--no-plots", "-q"
    )
    assert res.returncode == 3, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert "agent-f1 failed to start" in lines[0] and "eta" in lines[0]


def _start_world(tmp_path: Path, scenario: Path, run: str, *extra: str) -> tuple[Child, str]:
    endpoint = reserve_endpoint()
    world = Child(
        platoon_argv(
            "world",
            str(scenario),
            "--listen",
            endpoint,
            "--run",
            run,
            "--out",
            str(tmp_path / "world"),
            *extra,
        )
    )
    world.wait_line(": ready", 60)
    return world, endpoint


def test_agents_fetch_the_scenario_from_the_world(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 2.0)
    world, endpoint = _start_world(tmp_path, path, "fetch")
    agents = [
        Child(platoon_argv("agent", "--robot", r, "--connect", endpoint))
        for r in ("leader", "f1", "f2")
    ]
    try:
        assert world.wait(RUN_TIMEOUT_S) == 0, world.err
        for a in agents:
            assert a.wait(60) == 0, a.err
    finally:
        for c in (world, *agents):
            c.kill()
    report = json.loads((tmp_path / "world" / "world.json").read_text())
    assert set(report["agents"]) == {"leader", "f1", "f2"}
    assert report["bus"]["deadline_misses"] == {}


def test_sigkill_of_a_follower_then_restart_rejoins(tmp_path: Path) -> None:
    # Realtime, so the run lasts long enough in wall time for a restarted agent to join.
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 15.0)
    world, endpoint = _start_world(tmp_path, path, "kill", "--clock", "realtime", "--hold", "0.2")
    run_args = ["--connect", endpoint, "--run", "kill", str(path)]
    agents = {
        r: Child(platoon_argv("agent", "--robot", r, *run_args)) for r in ("leader", "f1", "f2")
    }
    restarted = None
    try:
        with BusProbe(endpoint, "kill") as probe:
            probe.wait_event("start", timeout=120)
            probe.wait_tick(100)
            agents["f2"].proc.kill()
            probe.wait_event("agent_lost", "f2")
            probe.wait_event("policy", "f2")  # hold, then brake
            restarted = Child(platoon_argv("agent", "--robot", "f2", *run_args))
            probe.wait_event("agent_joined", "f2", timeout=120)
            resumed = probe.wait(
                lambda tag, m: (
                    tag == "event"
                    and m.kind == "policy"
                    and m.robot == "f2"
                    and "resumed" in m.detail
                ),
                120,
                "f2 control resumed",
            )
            assert resumed.k < 1500
        assert world.wait(RUN_TIMEOUT_S) == 0, world.err
        for name in ("leader", "f1"):
            assert agents[name].wait(60) == 0
        assert restarted.wait(60) == 0
    finally:
        for c in (world, *agents.values(), *([restarted] if restarted else [])):
            c.kill()
    report = json.loads((tmp_path / "world" / "world.json").read_text())
    kinds = [(e["kind"], e["robot"]) for e in report["events"]]
    assert ("agent_lost", "f2") in kinds and ("agent_joined", "f2") in kinds
    assert report["bus"]["braked_ticks"].get("f2", 0) + report["bus"]["held_ticks"].get("f2", 0) > 0
    traj = Trajectory.load(tmp_path / "world" / "trajectory.npz")
    assert np.all(np.isfinite(traj.state))


def test_lockstep_kill_is_detected_and_run_completes(tmp_path: Path) -> None:
    # 10 s: the kill at tick 200, 0.5 s of hold, then braking to a stop fit easily.
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 10.0)
    world, endpoint = _start_world(tmp_path, path, "lk")
    run_args = ["--connect", endpoint, "--run", "lk", str(path)]
    agents = {
        r: Child(platoon_argv("agent", "--robot", r, *run_args)) for r in ("leader", "f1", "f2")
    }
    try:
        with BusProbe(endpoint, "lk") as probe:
            probe.wait_tick(200)
            agents["f1"].proc.kill()
            probe.wait_event("agent_lost", "f1")
        assert world.wait(RUN_TIMEOUT_S) == 0, world.err
    finally:
        for c in (world, *agents.values()):
            c.kill()
    report = json.loads((tmp_path / "world" / "world.json").read_text())
    assert report["bus"]["braked_ticks"]["f1"] > 0
    traj = Trajectory.load(tmp_path / "world" / "trajectory.npz")
    # Braked to a stop: f1's final speed is zero.
    assert abs(traj.state[-1, traj.column("f1"), 3]) < 1e-9


def test_two_runs_side_by_side(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 2.0)
    procs = [
        subprocess.Popen(
            platoon_argv(
                "run",
                "--allow-not-verified",
                str(path),
                "--out",
                str(tmp_path / f"r{i}"),
                "--no-plots",
                "-q",
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    try:
        for p in procs:
            _, err = p.communicate(timeout=RUN_TIMEOUT_S)
            assert p.returncode == 0, err
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    a, b = (json.loads((tmp_path / f"r{i}" / "summary.json").read_text()) for i in range(2))
    assert a["run_id"] != b["run_id"] and a["endpoint"] != b["endpoint"]
    assert Trajectory.load(tmp_path / "r0" / "trajectory.npz").equal(
        Trajectory.load(tmp_path / "r1" / "trajectory.npz")
    )


def test_sigterm_to_the_launcher_stops_every_child(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 300.0)
    endpoint = reserve_endpoint()
    launcher = Child(launcher_argv(path, tmp_path / "o", endpoint, "term", "--clock", "realtime"))
    try:
        with BusProbe(endpoint_when_up(launcher, endpoint), "term") as probe:
            probe.wait_tick(50, timeout=120)
            family = psutil.Process(launcher.proc.pid).children(recursive=True)
            assert len(family) >= 4  # world and three agents
            launcher.proc.send_signal(signal.SIGTERM)
            assert launcher.wait(60) == 130
        _, alive = psutil.wait_procs(family, timeout=30)
        assert not alive, alive
        assert "interrupted" in "\n".join(launcher.err)
    finally:
        launcher.kill()


def endpoint_when_up(launcher: Child, endpoint: str) -> str:
    """Wait until the launcher's world accepts connections (its log says ready)."""
    import time

    import zenoh

    from platoon.tools.bus.config import client_config

    deadline = time.monotonic() + 60
    while True:
        try:
            zenoh.open(client_config([endpoint], timeout_s=1.0)).close()
            return endpoint
        except zenoh.ZError:
            if time.monotonic() > deadline or launcher.proc.poll() is not None:
                raise


def test_overrides_reach_the_agents_and_match_in_process(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 5.0)
    out = tmp_path / "o"
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(path),
        "--out",
        str(out),
        "--no-plots",
        "-q",
        "--seed",
        "11",
        "--noise-free",
    )
    assert res.returncode == 0, res.stderr
    ref = run_in_process(load_scenario(path).with_overrides(seed=11, noise_free=True)).trajectory
    assert Trajectory.load(out / "trajectory.npz").equal(ref)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 11 and summary["noise_free"] is True
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]


def test_frozen_agent_misses_its_deadline_then_resumes(tmp_path: Path) -> None:
    # Long enough that the unawaited ticks after the miss (thousands a second) cannot end
    # the run before the thawed agent answers again.
    path = short_scenario(tmp_path, "paper-4.1-single-printed", 60.0)
    world, endpoint = _start_world(tmp_path, path, "frz", "--deadline", "1")
    agent = Child(
        platoon_argv("agent", "--robot", "leader", "--connect", endpoint, "--run", "frz", str(path))
    )
    try:
        with BusProbe(endpoint, "frz") as probe:
            probe.wait_tick(100)
            agent.proc.send_signal(signal.SIGSTOP)
            miss = probe.wait_event("deadline_miss", "leader")
            agent.proc.send_signal(signal.SIGCONT)
            back = probe.wait_event("agent_responsive", "leader")
            assert back.k > miss.k
        assert world.wait(RUN_TIMEOUT_S) == 0, world.err
        assert agent.wait(60) == 0, agent.err
    finally:
        agent.proc.send_signal(signal.SIGCONT)
        world.kill()
        agent.kill()
    report = json.loads((tmp_path / "world" / "world.json").read_text())
    assert report["bus"]["deadline_misses"]["leader"] >= 1
    assert report["bus"]["stale_commands"]["leader"] >= 1
    kinds = [e["kind"] for e in report["events"]]
    assert kinds.count("deadline_miss") >= 1 and "agent_responsive" in kinds


def test_agent_for_a_run_nobody_serves_times_out_with_status_5(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 2.0)
    world, endpoint = _start_world(tmp_path, path, "served", "--startup-timeout", "30")
    agent = Child(
        platoon_argv(
            "agent",
            "--robot",
            "f1",
            "--connect",
            endpoint,
            "--run",
            "other",
            "--fetch-timeout",
            "2",
        )
    )
    try:
        assert agent.wait(60) == 5
    finally:
        agent.kill()
        world.kill()
    (line,) = [ln for ln in agent.err if "no world answered for run 'other'" in ln]
    # The world took none of the queries: the hub knows no world for that run.
    assert " came back empty, 0 timed out; connected to peer " in line, line


def test_agents_started_before_their_world_connect_once_it_listens(tmp_path: Path) -> None:
    # platoon run starts the world and the agents together (docs/performance.md): an agent
    # that finds nothing listening keeps trying for --connect-timeout. The test holds the
    # world's port itself until both agents have knocked on it, so each has failed to
    # connect at least once before the world starts.
    path = short_scenario(tmp_path, "paper-5.1-formation-case1-printed", 0.5)
    robots = ("leader", "f1")
    children: list[Child] = []
    try:
        with socket.socket() as port:
            port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            port.bind(("127.0.0.1", 0))
            port.listen()
            port.settimeout(60.0)
            ep = f"tcp/127.0.0.1:{port.getsockname()[1]}"
            for robot in robots:
                argv = platoon_argv("agent", "--robot", robot, "--connect", ep)
                children.append(Child([*argv, "--connect-timeout", "120", "--run", "early"]))
            knocked = 0
            while knocked < len(robots):
                conn, _ = port.accept()  # an agent's attempt: refuse it by closing
                conn.close()
                knocked += 1
        world = Child(
            platoon_argv(
                "world", str(path), "--listen", ep, "--run", "early", "--out", str(tmp_path)
            )
        )
        children.append(world)
        world.wait_line(": finished", RUN_TIMEOUT_S)
        assert world.wait(30) == 0, world.err
        for agent in children[:-1]:
            assert agent.wait(30) == 0, agent.err
            assert any(": done: 50 commands" in line for line in agent.out), agent.out
    finally:
        for child in children:
            child.kill()
