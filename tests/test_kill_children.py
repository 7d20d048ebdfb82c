"""Killing any child of `platoon run` at a random moment ends cleanly: a documented status,
one line of error, and no process left behind.

An agent killed mid-run is ``test_distributed.py::test_lockstep_kill_is_detected_and_run_completes``
(and, in realtime, its restart test); the launcher itself, SIGTERM'd, is
``test_sigterm_to_the_launcher_stops_every_child``.
"""

from __future__ import annotations

import random
from pathlib import Path

import psutil
import pytest
from helpers import BusProbe, Child, launcher_argv, reserve_endpoint, short_scenario
from test_distributed import endpoint_when_up

#: What `platoon run` must end with when that child dies mid-run (docs/cli.md).
CASES = {
    # The launcher reports the world's death ("world failed: killed by SIGKILL"); a signal
    # is not a status, so 4.
    "world": ("world", {4}),
    # The run completes, but the log has no statistics: 4.
    "recorder": ("record", {4}),
    # Its agents die with it; the world holds, then brakes, their robots to the end of the
    # run, and the launcher reports the template's death ("template failed: killed by
    # SIGKILL; its agents died with it"): infrastructure, 4.
    "template": ("agent-template", {4}),
}


@pytest.mark.parametrize("kind", sorted(CASES))
def test_killing_a_child_at_a_random_moment_leaves_nothing_behind(
    tmp_path: Path, kind: str
) -> None:
    marker, statuses = CASES[kind]
    tick = random.Random(f"kill-{kind}").randrange(20, 500)  # seeded: the same moment each run
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 8.0)
    endpoint = reserve_endpoint()
    run = f"kill-{kind}"
    launcher = Child(launcher_argv(path, tmp_path / "o", endpoint, run))
    try:
        with BusProbe(endpoint_when_up(launcher, endpoint), run) as probe:
            probe.wait_tick(tick, timeout=120)
            family = psutil.Process(launcher.proc.pid).children(recursive=True)
            victims = [p for p in family if f"platoon {marker}" in " ".join(p.cmdline())]
            assert len(victims) == 1, [p.cmdline() for p in family]
            victims[0].kill()
        status = launcher.wait(120)
        _, alive = psutil.wait_procs(family, timeout=30)
        assert not alive, [p.cmdline() for p in alive]
    finally:
        launcher.kill()
    err = "\n".join(launcher.err)
    assert status in statuses, (status, err[-500:])
    assert "Traceback" not in err
    if status not in (0, 1):
        errors = [line for line in launcher.err if line.startswith("platoon: error:")]
        assert len(errors) == 1, err[-500:]
        print(f"\n{kind} killed at tick {tick}: exit {status}: {errors[0]}")
        if kind == "world":
            assert errors[0] == "platoon: error: world failed: killed by SIGKILL"
        if kind == "template":
            assert errors[0] == (
                "platoon: error: template failed: killed by SIGKILL; its agents died with it"
            )
