"""Real network faults, made by the kernel, show their effect on a realtime run.

The world runs in one network namespace and the three agents in another, joined by a
veth pair (:mod:`netns`). A baseline run on the clean link is compared with a run whose
link ``tc`` impairs from the moment the world is ``running`` until its ``stop`` event.
The scenario's own channel is fault-free, so every difference comes from the network:

- ``netem``: delay and loss on both veth ends. Zenoh runs over TCP, so loss shows up as
  retransmission delay, not as lost messages. Needs ``CONFIG_NET_SCH_NETEM``, which not
  every kernel has (the test skips then, saying so).
- ``tbf``: a token-bucket rate limit on both veth ends, below the rate the baseline run
  sent at, so every message waits in the queue in front of the link. Needs only
  ``CONFIG_NET_SCH_TBF``.

Either way commands come back after their tick: the world counts deadline misses and
applies stale commands, and the followers' formation error grows.
"""

from __future__ import annotations

import functools
import json
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import Child, platoon_argv, short_scenario
from netns import TwoHosts, make_two_hosts, unavailable_reason

from platoon.protocol.scenario import load_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict.truth import fill_true_errors

_REASON = unavailable_reason()
pytestmark = pytest.mark.skipif(
    _REASON is not None, reason=f"network-fault test skipped: {_REASON}"
)

ROBOTS = ("leader", "f1", "f2")
SCENARIO = "paper-5.2-formation-case2-printed"

#: Sim seconds of each run: 500 ticks of dt = 0.01 s, about 5 s of wall time.
DURATION_S = 5.0
TICKS = 500

#: Delay and loss on each end (30 ms each way: a command is due 10 ms after its
#: measurement, so it is always late). The loss is kept low because TCP's throughput
#: falls with loss; near the run's rate the queues grow without bound and the sessions
#: time out instead of merely running late.
NETEM = ("netem", "delay", "30ms", "loss", "2%")

#: The rate-limit run gets this fraction of the rate each end sent at in the baseline.
#: At 1.3 times that rate the limit delayed nothing; at 0.15 times the backlog grew so
#: fast that the Zenoh sessions lapsed within the run and the agents exited.
TBF_FRACTION = 0.7


@functools.cache
def _qdisc_reason(*qdisc: str) -> str | None:
    """Why a ``qdisc`` cannot be put on a veth here, or None if it can (asked once)."""
    if _REASON is not None:
        return _REASON
    hosts = make_two_hosts()
    try:
        hosts.tc(hosts.a, "qdisc", "add", "dev", hosts.veth_a, "root", *qdisc)
    except RuntimeError as exc:
        return f"this kernel has no '{qdisc[0]}' qdisc ({exc})"
    finally:
        hosts.close()
    return None


_TBF_PROBE = ("tbf", "rate", "1mbit", "burst", "4kb", "latency", "200ms")


def _require(*qdisc: str) -> None:
    reason = _qdisc_reason(*qdisc)
    if reason is not None:
        pytest.skip(f"{qdisc[0]} test skipped: {reason}")


@pytest.fixture
def hosts() -> Iterator[TwoHosts]:
    pair = make_two_hosts()
    try:
        yield pair
    finally:
        pair.close()


def _links(hosts: TwoHosts) -> tuple[tuple[str, str], tuple[str, str]]:
    """(namespace, device) of both veth ends: world to agents first, then back."""
    return ((hosts.a, hosts.veth_a), (hosts.b, hosts.veth_b))


def _tx_bytes(hosts: TwoHosts) -> list[int]:
    """Bytes each veth end has sent so far."""
    sent = []
    for ns, dev in _links(hosts):
        res = subprocess.run(
            ["ip", "-j", "-s", "-n", ns, "link", "show", "dev", dev],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
        sent.append(int(json.loads(res.stdout)[0]["stats64"]["tx"]["bytes"]))
    return sent


@dataclass
class Outcome:
    """What one run showed."""

    misses: int
    error: float
    #: Bits per second each veth end sent while the world was running.
    rates: list[float]
    report: dict[str, Any]

    def line(self) -> str:
        rt = self.report["realtime"]
        bus = self.report["bus"]
        return (
            f"misses {self.misses}, follower error {self.error:.3f} m, "
            f"rates {[round(r / 1000) for r in self.rates]} kbit/s, "
            f"jitter p50/p99/max {rt['jitter_p50_s']:.4f}/{rt['jitter_p99_s']:.4f}/"
            f"{rt['jitter_max_s']:.4f} s, held {sum(bus['held_ticks'].values())}, "
            f"braked {sum(bus['braked_ticks'].values())}"
        )


def _follower_error(scenario_path: Path, out: Path) -> float:
    """Mean true position-error norm of the followers over the second half of the run.

    The first half holds most of the formation's transient (the robots start at rest and
    the offsets shrink at rate 1/s), which is the same in every run.
    """
    traj = Trajectory.load(out / "trajectory.npz")
    fill_true_errors(load_scenario(scenario_path), traj)
    cols = [traj.column(r) for r in ROBOTS[1:]]
    half = traj.error.shape[0] // 2
    return float(np.linalg.norm(traj.error[half:, cols, :2], axis=-1).mean())


def _run(
    hosts: TwoHosts, scenario_path: Path, out: Path, run: str, fault: list[tuple[str, ...]] | None
) -> Outcome:
    """One realtime run; ``fault[i]`` impairs link end ``i`` while the world runs."""
    endpoint = f"tcp/{hosts.addr_a}:7447"
    world = Child(
        hosts.exec_argv(
            hosts.a,
            platoon_argv(
                "world",
                str(scenario_path),
                "--listen",
                endpoint,
                "--run",
                run,
                "--out",
                str(out),
                "--clock",
                "realtime",
                "--startup-timeout",
                "90",
                # Logs every event to stderr, "stop" among them.
                "--verbose",
            ),
        )
    )
    agents: list[Child] = []
    try:
        world.wait_line(": ready", 60)
        agents = [
            Child(
                hosts.exec_argv(hosts.b, platoon_argv("agent", "--robot", r, "--connect", endpoint))
            )
            for r in ROBOTS
        ]
        try:
            world.wait_line(": running", 120)
        except AssertionError:
            raise AssertionError(_last_words(world, agents)) from None
        sent0, t0 = _tx_bytes(hosts), time.monotonic()
        if fault is not None:
            for (ns, dev), qdisc in zip(_links(hosts), fault, strict=True):
                hosts.tc(ns, "qdisc", "add", "dev", dev, "root", *qdisc)
        # Lift the fault once the last tick is done. The stop event queues behind the
        # backlog the fault built up, and the world waits only a few seconds for the
        # agents to leave; with the fault still on, the agents see its token go before
        # the stop event and exit with "the world ... disappeared".
        world.wait_line("event stop ", 120)
        sent1, t1 = _tx_bytes(hosts), time.monotonic()
        if fault is not None:
            for ns, dev in _links(hosts):
                hosts.tc(ns, "qdisc", "del", "dev", dev, "root")
        assert world.wait(60) == 0, _last_words(world, agents)
        for a in agents:
            assert a.wait(60) == 0, _last_words(world, agents)
    finally:
        for c in (world, *agents):
            c.kill()
    report = json.loads((out / "world.json").read_text())
    assert report["failed"] is None
    assert report["realtime"]["ticks"] == TICKS
    return Outcome(
        misses=sum(report["bus"]["deadline_misses"].get(r, 0) for r in ROBOTS),
        error=_follower_error(scenario_path, out),
        rates=[8 * (b - a) / (t1 - t0) for a, b in zip(sent0, sent1, strict=True)],
        report=report,
    )


def _last_words(world: Child, agents: list[Child]) -> str:
    """The world's and every agent's exit status and last stderr lines, for a failure.

    A world that times out names the agent it lacks; only that agent's own output says
    why it never came up. One still running is asked for its threads' stacks first (where
    it is stuck), then killed.
    """
    lines = []
    for child in (world, *agents):
        status = child.proc.poll()
        child.dump_stacks(10.0)
        tail = child.err[-5:] if status is not None else child.err[-60:]
        lines.append(f"{' '.join(child.argv[-8:])}: exit {status}: " + "\n  ".join(tail))
    return "\n".join(lines)


def _compare(base: Outcome, hurt: Outcome, what: str) -> None:
    print(f"\n{what}\n  baseline: {base.line()}\n  impaired: {hurt.line()}")
    # On a busy machine the baseline may miss a few deadlines too.
    assert hurt.misses > base.misses, (base.line(), hurt.line())
    assert hurt.misses >= 20, hurt.line()
    assert hurt.error > base.error, (base.line(), hurt.line())


def test_netem_delay_and_loss_make_commands_late(tmp_path: Path, hosts: TwoHosts) -> None:
    _require(*NETEM)
    path = short_scenario(tmp_path, SCENARIO, DURATION_S)
    base = _run(hosts, path, tmp_path / "base", "base", None)
    hurt = _run(hosts, path, tmp_path / "netem", "netem", [NETEM, NETEM])
    _compare(base, hurt, f"netem {' '.join(NETEM[1:])} on both ends")


def test_rate_limit_makes_commands_late(tmp_path: Path, hosts: TwoHosts) -> None:
    _require(*_TBF_PROBE)
    path = short_scenario(tmp_path, SCENARIO, DURATION_S)
    base = _run(hosts, path, tmp_path / "base", "base", None)
    limits = [
        ("tbf", "rate", f"{round(TBF_FRACTION * r / 1000)}kbit", "burst", "4kb", "latency", "200ms")
        for r in base.rates
    ]
    hurt = _run(hosts, path, tmp_path / "tbf", "tbf", limits)
    _compare(base, hurt, f"tbf {[q[2] for q in limits]} on the two ends")
