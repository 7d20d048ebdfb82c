"""32 robots across hosts: the world in one network namespace, 8 agents in each of four.

The hosts are :class:`platoon.tools.bench.hosts.Star`: a bridge in the world's namespace,
one rate-limited veth link per agent namespace. In each agent namespace one
``platoon agent --robot …`` command forks the agents of its 8 robots, which fetch the
scenario from the world. Nothing about time is asserted here (``platoon bench --only
hosts`` measures it): the lockstep run must be exactly the in-process run. The realtime run
over the same hosts is the quick bench's ``hosts`` figure, which ``tests/test_bench.py``
runs and checks (every tick run and counted, nothing rejected, bit-identity in lockstep).
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

from platoon.protocol.keys import RunKeys
from platoon.protocol.scenario import load_scenario
from platoon.tools.bench import hosts
from platoon.tools.inprocess import run_in_process

_REASON = hosts.unavailable_reason()
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"hosts test skipped: {_REASON}")

#: Simulated seconds of each run: 150 ticks at 50 Hz.
RUN_S = 3.0
#: Wall seconds a forked agent gets to show its own command line (``setproctitle``).
TITLE_TIMEOUT_S = 30.0
#: Wall seconds between looks at the forked agents' command lines.
POLL_S = 0.05


@pytest.fixture(scope="module")
def star() -> Iterator[hosts.Star]:
    with hosts.Star() as s:
        yield s
    assert s.leftovers() == []


def _agents_of(proc: subprocess.Popen[Any]) -> dict[str, int]:
    """The robots an agent command forked, each with its process id, once retitled."""
    family = psutil.Process(proc.pid).children()
    deadline = time.monotonic() + TITLE_TIMEOUT_S
    while True:
        titles = {p.pid: " ".join(p.cmdline()).split() for p in family}
        if all(t[:3] == ["platoon", "agent", "--robot"] for t in titles.values()):
            return {t[3]: pid for pid, t in titles.items()}
        assert time.monotonic() < deadline, titles
        psutil.wait_procs(family, timeout=POLL_S)


def test_lockstep_over_four_hosts_is_the_in_process_run(tmp_path: Path, star: hosts.Star) -> None:
    path = hosts.hosts_scenario(tmp_path / "hosts.toml", RUN_S)
    seen: dict[str, dict[str, Any]] = {}

    def inspect(agents: dict[str, subprocess.Popen[Any]]) -> None:
        # Before the world starts: every agent is alive, trying to reach it.
        for ns, proc in agents.items():
            seen[ns] = {
                "parent": proc.pid,
                "agents": _agents_of(proc),
                "here": star.pids(ns),
                "elsewhere": set().union(*(star.pids(o) for o in star.namespaces() if o != ns)),
            }

    run = hosts.run_star(star, path, tmp_path / "out", "lockstep", run="ls32", inspect=inspect)
    assert set(seen) == set(star.agent_ns)
    for ns, got in seen.items():
        pids = {got["parent"], *got["agents"].values()}
        assert sorted(got["agents"]) == sorted(run.robots[ns]) and len(got["agents"]) == 8
        assert pids <= got["here"], (ns, pids, got["here"])
        assert not pids & got["elsewhere"]
    scen = load_scenario(path)
    ids = [r.id for r in scen.robots]
    assert sorted(r for group in run.robots.values() for r in group) == sorted(ids)
    bus, keys = run.world["bus"], RunKeys("ls32")
    assert run.world["lockstep"]["ticks"] == scen.ticks == 150
    # Every robot's command of every tick reached the world, and none was refused.
    assert {r: bus["received"].get(keys.cmd(r)) for r in ids} == dict.fromkeys(ids, scen.ticks)
    assert bus["rejected"] == {} and bus["deadline_misses"] == {}
    assert set(run.world["agents"]) == set(ids)
    # Every link carried the run's traffic through its token bucket.
    assert all(c["packets"] > 0 for c in run.links.values()), run.links
    ref = run_in_process(scen).trajectory
    got = np.load(tmp_path / "out" / "trajectory.npz")
    for key in ("state", "u", "requested"):
        assert np.array_equal(got[key], getattr(ref, key)), key
