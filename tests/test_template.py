"""The agent template: `platoon run` forks its agents from one process that imported the
numerical stack once (tools/launch/template.py), with real processes and sessions.

Bit-identity of forked and exec'd agents with the in-process reference is
``test_distributed.py::test_lockstep_is_bit_identical_to_in_process``; process faults
(kill, freeze, restart) on forked agents are that file's and ``test_faults_distributed.py``'s.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import psutil
from helpers import (
    BusProbe,
    Child,
    launcher_argv,
    platoon_argv,
    reserve_endpoint,
    run_cli,
    short_scenario,
)
from test_distributed import endpoint_when_up

from platoon.tools.launch.template import TEMPLATE_TITLE


def _launch(tmp_path: Path, run: str, endpoint: str, duration: float, **env: str) -> Child:
    import os

    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", duration)
    argv = launcher_argv(path, tmp_path / "o", endpoint, run, "--clock", "realtime")
    return Child(argv, env=dict(os.environ, **env) if env else None)


def test_agents_are_forked_by_the_template_and_die_with_a_killed_launcher(
    tmp_path: Path,
) -> None:
    endpoint = reserve_endpoint()
    launcher = _launch(tmp_path, "tpl", endpoint, 300.0)
    try:
        with BusProbe(endpoint_when_up(launcher, endpoint), "tpl") as probe:
            probe.wait_tick(50, timeout=120)
            family = psutil.Process(launcher.proc.pid).children(recursive=True)
            titles = {p.pid: " ".join(p.cmdline()).strip() for p in family}
            templates = [p for p in family if titles[p.pid] == TEMPLATE_TITLE]
            assert len(templates) == 1, titles
            agents = [p for p in family if titles[p.pid].startswith("platoon agent --robot ")]
            robots = {titles[p.pid].split()[3] for p in agents}
            assert robots == {"leader", "f1", "f2"}, titles
            # Forked by the template, not spawned by the launcher.
            assert {p.ppid() for p in agents} == {templates[0].pid}
            # Nothing cleans up after a SIGKILL but the kernel: the launcher's death
            # signals the template, whose death signals the agents.
            launcher.proc.send_signal(signal.SIGKILL)
            assert launcher.wait(30) == -signal.SIGKILL
        _, alive = psutil.wait_procs(family, timeout=30)
        assert not alive, [titles[p.pid] for p in alive]
    finally:
        launcher.kill()


def test_a_template_that_cannot_import_its_stack_is_one_line(tmp_path: Path) -> None:
    # A clarabel that fails to import shadows the real one, for the template only: the
    # launcher and the world never import it.
    shadow = tmp_path / "shadow" / "clarabel"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('raise ImportError("clarabel broken for this test")\n')
    endpoint = reserve_endpoint()
    launcher = _launch(tmp_path, "broken", endpoint, 2.0, PYTHONPATH=str(shadow.parent))
    try:
        status = launcher.wait(120)
        # Its last lines may still be in the pipes when it exits.
        launcher.wait_line("error", 10)
    finally:
        launcher.kill()
    err = [line for line in launcher.err if line.strip()]
    assert status == 4, err
    assert err == [
        "platoon: error: template failed to start: cannot import the agents' stack: "
        "clarabel broken for this test"
    ]
    log = (tmp_path / "o" / "logs" / "template.log").read_text()
    assert "clarabel broken for this test" in log


def test_the_summary_breaks_the_start_up_down(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-designed", 1.0)
    phases = ("session_s", "fetch_s", "design_s")
    for mode in ("fork", "exec"):
        out = tmp_path / mode
        res = run_cli(
            "run", "--allow-not-verified", str(path), "-o", str(out), "--no-plots", "-q",
            "--no-record", "--agent-start", mode,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        s = json.loads((out / "summary.json").read_text())
        assert s["agent_start"] == mode
        assert (s["template_ready_s"] is not None) == (mode == "fork")
        assert ("template" in s["exit_codes"]) == (mode == "fork")
        assert set(s["exit_codes"].values()) == {0}
        for rid, a in s["agents"].items():
            assert ("fork_s" in a) == (mode == "fork"), rid
            # Every phase happened after the agent started and before it was ready, and
            # it started before the world's tick 0. (Its "ready" line may be read after the
            # world's "running" line: two pipes, read by two threads.)
            assert all(a[k] > 0 for k in phases), a
            assert sum(a[k] for k in phases) <= a["ready_s"], a
            assert a["started_s"] < s["startup_to_tick0_s"], a
            if mode == "fork":
                assert a["fork_s"] <= a["ready_s"], a


def test_one_agent_command_for_several_robots_forks_one_process_each(tmp_path: Path) -> None:
    """`platoon agent --robot A --robot B …` by hand: one process per robot, forked, and
    the run bit-identical (states and commands) to the in-process reference."""
    import numpy as np

    from platoon.protocol.scenario import load_scenario
    from platoon.tools.inprocess import run_in_process

    path = short_scenario(tmp_path, "paper-5.2-formation-case2-designed", 3.0)
    endpoint = reserve_endpoint()
    world = Child(
        platoon_argv(
            "world", str(path), "--listen", endpoint, "--run", "hand", "--out", str(tmp_path / "w")
        )
    )
    agents = Child(
        platoon_argv(
            "agent", "--robot", "leader", "--robot", "f1", "--robot", "f2",
            "--connect", endpoint, "--run", "hand", "--connect-timeout", "60",
        )
    )  # fmt: skip
    try:
        agents.wait_line("platoon-agent f2: ready", 120)
        family = psutil.Process(agents.proc.pid).children()
        titles = sorted(" ".join(p.cmdline()).strip() for p in family)
        assert [t.split()[:4] for t in titles] == [
            ["platoon", "agent", "--robot", r] for r in ("f1", "f2", "leader")
        ], titles
        assert agents.wait(120) == 0, agents.err[-5:]
        assert world.wait(60) == 0, world.err[-5:]
    finally:
        agents.kill()
        world.kill()
    done = [line for line in agents.out if ": done: " in line]
    assert len(done) == 3, agents.out
    ref = run_in_process(load_scenario(path)).trajectory
    got = np.load(tmp_path / "w" / "trajectory.npz")
    for key in ("state", "u", "requested"):
        assert np.array_equal(got[key], getattr(ref, key)), key


def test_several_robots_fail_like_their_first_failure_and_stop_on_sigterm(
    tmp_path: Path,
) -> None:
    endpoint = reserve_endpoint()
    # Nobody listens: each agent gives up after its connect timeout, with status 6.
    res = run_cli(
        "agent", "--robot", "a", "--robot", "b", "--connect", endpoint, "--connect-timeout", "0.5"
    )
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.returncode == 6, res.stderr
    assert sorted(line.split(":")[2].strip() for line in lines) == ["agent a", "agent b"], lines
    assert "Traceback" not in res.stderr
    res = run_cli("agent", "--robot", "a", "--robot", "a", "--connect", endpoint)
    assert res.returncode == 2 and "a robot is given twice" in res.stderr, res.stderr
    # A SIGTERM to the parent reaches every agent; nothing is left behind.
    agents = Child(
        platoon_argv(
            "agent", "--robot", "a", "--robot", "b", "--connect", endpoint,
            "--connect-timeout", "120", "--run", "nobody",
        )
    )  # fmt: skip
    try:
        agents.wait_line("platoon-agent a: forked, pid ", 60)
        agents.wait_line("platoon-agent b: forked, pid ", 60)
        family = psutil.Process(agents.proc.pid).children()
        assert len(family) == 2, family
        agents.proc.send_signal(signal.SIGTERM)
        assert agents.wait(30) == 130, agents.err
        _, alive = psutil.wait_procs(family, timeout=30)
        assert not alive
    finally:
        agents.kill()
    assert agents.err[-1] == "platoon: error: agent: interrupted; every agent process was stopped"
