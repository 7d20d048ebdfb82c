"""Every failure ends in one line and a documented status, with no process left behind.

The cases not covered elsewhere: a port already in use, an agent missing at start-up, a
world that disappears mid-run, a full disk while recording. (Elsewhere: bad scenario files
and an infeasible design in ``test_cli.py``, an unreachable endpoint in
``test_multihost.py``, killed children in ``test_kill_children.py`` and
``test_distributed.py``, bad ``--secure`` directories in ``test_security.py``.) The
conftest fixture fails any test whose child processes outlive it.
"""

from __future__ import annotations

import signal
import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers import Child, platoon_argv, reserve_endpoint, run_cli, short_scenario

from platoon.tools.console import STACK_DUMP_SIGNAL
from platoon.world.process import startup_shortfall

CASE2 = "paper-5.2-formation-case2-printed"
ROBOTS = ("leader", "f1", "f2")


def _one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln]
    assert "Traceback" not in stderr, stderr
    assert len(lines) == 1 and lines[0].startswith("platoon: error: "), lines
    return lines[0]


def test_a_port_in_use_is_status_6_for_the_world_and_for_run(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, CASE2, 1.0)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ep = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        for args in (("world", str(path)), ("run", str(path), "--out", str(tmp_path / "o"))):
            got = run_cli(*args, "--listen", ep)
            assert got.returncode == 6, got.stderr
            line = _one_error_line(got.stderr)
            assert "Address already in use" in line and ep.split("/")[1] in line, line


def test_a_missing_agent_times_out_naming_it(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, CASE2, 1.0)
    got = run_cli("world", str(path), "--listen", reserve_endpoint(), "--startup-timeout", "1")
    assert got.returncode == 5, got.stderr
    line = _one_error_line(got.stderr)
    assert line.endswith("start-up timed out after 1 s: no agent for f1, f2, leader"), line


def test_a_waiting_world_prints_its_stacks_on_sigusr1_and_goes_on(
    tmp_path: Path, children: list[Child]
) -> None:
    path = short_scenario(tmp_path, CASE2, 1.0)
    ep = reserve_endpoint()
    world = Child(platoon_argv("world", str(path), "--listen", ep, "--startup-timeout", "600"))
    children.append(world)
    world.wait_line(": ready", 60)
    assert STACK_DUMP_SIGNAL is not None  # POSIX
    world.proc.send_signal(STACK_DUMP_SIGNAL)
    world.wait_line("(most recent call first)", 30)
    # Its main thread's stack names the world's serving function. Not the exact wait:
    # the signal can land while the main thread is still inside the echo of "ready".
    world.wait_line(" in serve", 30)
    assert world.proc.poll() is None, "the stack dump ended the process"


def test_rust_log_turns_on_zenohs_own_log_and_only_then() -> None:
    # An agent that finds nothing listening: Zenoh's runtime says which ZID it took (an
    # INFO line of its own log, which zenoh-python writes to stdout) only when RUST_LOG
    # asks for it; the one error line and the exit status are the same either way.
    endpoint = reserve_endpoint()
    argv = ("agent", "--robot", "leader", "--connect", endpoint, "--connect-timeout", "0.2")
    quiet = run_cli(*argv, "--run", "x")
    logged = run_cli(*argv, "--run", "x", env={"RUST_LOG": "zenoh::net::runtime=info"})
    assert quiet.returncode == logged.returncode == 6, (quiet.stderr, logged.stderr)
    assert "Using ZID" not in quiet.stdout + quiet.stderr, quiet
    assert "Using ZID" in logged.stdout, logged
    assert _one_error_line(quiet.stderr) == _one_error_line(logged.stderr)


def test_the_start_up_timeout_tells_an_agent_never_seen_from_one_that_left() -> None:
    # The message of the timeout above, for every kind of shortfall at once (the world
    # builds it with this function; an agent that comes and goes cannot be timed against
    # the world's start-up wait without making the test depend on the machine's load).
    got = startup_shortfall(
        ("leader", "f1", "f2", "f3"),
        alive={"f2", "f3"},
        ever_alive={"f1", "f2", "f3"},
        gains={"f3"},
        recorder_missing=True,
    )
    assert got == (
        "no agent for leader; the agent of f1 left before the start; no gains from f2; no recorder"
    )
    assert startup_shortfall(("leader",), (), (), (), recorder_missing=False) == (
        "no agent for leader"
    )


@pytest.fixture
def children() -> Iterator[list[Child]]:
    started: list[Child] = []
    yield started
    for child in started:
        child.kill()


def test_agents_exit_7_when_the_world_disappears_mid_run(
    tmp_path: Path, children: list[Child]
) -> None:
    path = short_scenario(tmp_path, CASE2, 600.0)  # far longer than the test
    ep = reserve_endpoint()
    world = Child(platoon_argv("world", str(path), "--listen", ep, "--run", "gone"))
    children.append(world)
    world.wait_line(": ready", 60)
    agents = {}
    for robot in ROBOTS:
        agents[robot] = Child(
            platoon_argv("agent", "--robot", robot, "--connect", ep, "--run", "gone")
        )
        children.append(agents[robot])
    world.wait_line(": running", 120)
    world.proc.send_signal(signal.SIGKILL)
    assert world.wait(30) == -signal.SIGKILL
    for robot, agent in agents.items():
        assert agent.wait(60) == 7, (robot, agent.err)
        line = _one_error_line("\n".join(agent.err))
        assert line == (
            f"platoon: error: agent {robot}: the world of run gone disappeared before the "
            "end of the run"
        ), line


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    mount = tmp_path / "small"
    mount.mkdir()
    got = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
        check=False,
    )
    if got.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {got.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk_is_one_line_naming_the_file_and_the_log_is_salvageable(
    tmp_path: Path, small_disk: Path
) -> None:
    path = short_scenario(tmp_path, CASE2, 10.0)
    out = small_disk / "out"
    got = run_cli("run", str(path), "--out", str(out), "--no-plots", "-q")
    assert got.returncode == 4, got.stderr
    line = _one_error_line(got.stderr)
    assert line.startswith("platoon: error: world failed: ") and line.endswith(
        f"{out}/trajectory.npz: No space left on device"
    ), line
    recorder = (out / "logs" / "recorder.log").read_text().strip().splitlines()[-1]
    assert recorder == f"platoon: error: record: {out}/session.mcap: No space left on device"
    # What the recorder wrote before the disk filled is still readable.
    info = run_cli("info", str(out / "session.mcap"))
    assert info.returncode == 0, info.stderr
    assert "salvaged" in info.stdout.lower(), info.stdout
