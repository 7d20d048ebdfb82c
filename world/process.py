"""The world process: the plant of every robot on a Zenoh bus.

One world serves one run. It publishes every live robot's measurement on
``meas/<robot>``, collects the replies on ``cmd/<robot>``, integrates, and publishes the
ground truth on ``state/<robot>`` (key layout: :mod:`platoon.protocol.keys`; messages:
:mod:`platoon.protocol.wire`).

Clocks
------
``lockstep``
    For each tick ``k`` the world publishes the measurements, waits for the command of
    tick ``k`` from every live, responsive agent (up to ``deadline_s`` of wall time), then
    integrates with the commands applied in robot-id order. With every agent answering,
    the run is bit-identical to the in-process reference.
``realtime``
    The world ticks every ``dt`` of a monotonic clock. A command for tick ``k`` that
    arrives before tick ``k + 1`` is due is applied over step ``k``; otherwise that is a
    deadline miss and the robot's previous command is held (zero-order hold).

The channel
-----------
Every message to and from an agent crosses its simulated link (:mod:`platoon.world.channel`),
where the scenario's ``[[fault]]`` entries and live faults (``platoon fault``, on the
``control/fault`` queryable) act. The world waits only for replies to the measurements it
delivered, and each robot applies its newest effective command (:mod:`platoon.world.actuator`).
Every applied fault is a ``fault`` message on ``faults``.

Process faults
--------------
With ``process_faults`` (set by ``platoon run``, which owns the agent processes), the
world asks its launcher to kill, restart, freeze or thaw an agent at the scheduled tick
by a status line ``fault <action> <robot>`` and, in lockstep, waits for the launcher's
``ack`` on stdin and for the effect (the token gone, or back with gains), so sim time
stands still while the launcher acts and the run stays reproducible.

Losing an agent
---------------
An agent is *lost* when its liveliness token disappears (it died or disconnected) and
*unresponsive* after a missed deadline; the world stops waiting for it in either case, and
waits again once it answers a current tick or its token reappears. A robot without a
fresh command gets the ``policy``: ``hold-brake`` holds its last command for ``hold_s``
sim seconds and then brakes it to a stop (``a = −v/dt`` within the limit, ``ω = 0``);
``abort`` ends the run as failed. Every change is an event on ``events``.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from platoon.protocol.bus import DATA_QOS, MEAS_QOS, Inbox
from platoon.protocol.constants import (
    CLOCKS,
    DEFAULT_DEADLINE_S,
    DEFAULT_HOLD_S,
    DEFAULT_POLICY,
    DEFAULT_STARTUP_TIMEOUT_S,
    POLICIES,
)
from platoon.protocol.heap import freeze_startup_heap
from platoon.protocol.keys import RunKeys
from platoon.protocol.messages import Command
from platoon.protocol.scenario import Scenario
from platoon.protocol.wire import (
    MAX_DETAIL_CHARS,
    EventMsg,
    FaultMsg,
    GainsMsg,
    encode,
)
from platoon.world.channel import FaultEvent
from platoon.world.clocks import Clocks
from platoon.world.errors import StartupTimeout, WorldFailure
from platoon.world.handlers import BusHandlers
from platoon.world.process_faults import ProcessFaults
from platoon.world.report import WorldStats, world_report
from platoon.world.ticker import Ticker

__all__ = ["WorldOptions", "serve"]

log = logging.getLogger("platoon.world")


@dataclass(frozen=True)
class WorldOptions:
    """How the world runs.

    Attributes
    ----------
    run : str
        Run id; every key is under ``platoon/<run>/``.
    clock : {"lockstep", "realtime"}
        See the module docstring.
    deadline_s : float
        Lockstep: wall time to wait for a tick's commands before declaring a miss.
    startup_timeout_s : float
        Wall time to wait for every agent's liveliness token and gains.
    policy : {"hold-brake", "abort"}
        What a robot without a fresh command gets.
    hold_s : float
        Sim seconds to hold the last command before braking.
    out_dir : Path or None
        Where to write ``trajectory.npz`` and ``world.json``.
    seed, noise_free
        The overrides already applied to the scenario, served to agents with it.
    expect_recorder : bool
        Also wait for the recorder's token before tick 0, so the log misses nothing.
    process_faults : bool
        A launcher reads this world's status lines and acknowledges process faults on
        its stdin; without it, scheduled process faults are skipped (with an event).
    """

    run: str
    clock: str = "lockstep"
    deadline_s: float = DEFAULT_DEADLINE_S
    startup_timeout_s: float = DEFAULT_STARTUP_TIMEOUT_S
    policy: str = DEFAULT_POLICY
    hold_s: float = DEFAULT_HOLD_S
    out_dir: Path | None = None
    seed: int | None = None
    noise_free: bool = False
    expect_recorder: bool = False
    process_faults: bool = False


class _WorldBus:
    """The world's Zenoh entities and per-key sequence numbers."""

    def __init__(
        self, session: zenoh.Session, keys: RunKeys, robots: tuple[str, ...], inbox: Inbox
    ) -> None:
        self.session = session
        self.keys = keys
        self.inbox = inbox
        self.seq: Counter[str] = Counter()
        self.meas_pub = {r: session.declare_publisher(keys.meas(r), **MEAS_QOS) for r in robots}
        self.state_pub = {r: session.declare_publisher(keys.state(r), **DATA_QOS) for r in robots}
        self.event_pub = session.declare_publisher(keys.events, **DATA_QOS)
        self.cmd_sub = session.declare_subscriber(keys.cmd_all, inbox.sink("cmd"))
        self.gains_sub = session.declare_subscriber(keys.gains_all, inbox.sink("gains"))
        self.alive_sub = session.liveliness().declare_subscriber(
            keys.alive_agents, inbox.sink("alive"), history=True
        )
        self.scenario_q = session.declare_queryable(keys.scenario, inbox.sink("scenario_query"))
        self.recorder_sub = session.liveliness().declare_subscriber(
            keys.alive_recorder, inbox.sink("recorder"), history=True
        )
        self.fault_pub = session.declare_publisher(keys.faults, **DATA_QOS)
        self.control_q = session.declare_queryable(keys.control_fault, inbox.sink("fault_ctl"))
        self.token = session.liveliness().declare_token(keys.alive_world)

    def next_seq(self, key: str) -> int:
        n = self.seq[key]
        self.seq[key] = n + 1
        return n

    def event_payload(self, key: str, k: int, kind: str, robot: str | None, detail: str) -> bytes:
        """An encoded event of tick ``k`` on ``key`` (the next ``seq`` of that key).

        A refused message's key or reason may be long: the detail is cut to
        ``MAX_DETAIL_CHARS`` so that the event stays decodable.
        """
        msg = EventMsg(
            run=self.keys.run,
            seq=self.next_seq(key),
            k=k,
            kind=kind,
            robot=robot,
            detail=detail[:MAX_DETAIL_CHARS],
        )
        return encode(msg)

    def close(self) -> None:
        for entity in (
            self.token,
            self.cmd_sub,
            self.gains_sub,
            self.alive_sub,
            self.recorder_sub,
            self.scenario_q,
            self.control_q,
        ):
            entity.undeclare()


class _WorldServer(BusHandlers, ProcessFaults, Clocks):
    """One world on the bus: the state its concerns share (see the module docstring).

    The concerns are mixins, each in its own module: the inbox handlers and live faults
    (:mod:`platoon.world.handlers`), process faults (:mod:`platoon.world.process_faults`)
    and the two clocks' loops (:mod:`platoon.world.clocks`); this class holds the state,
    the events, start-up and the report.
    """

    def __init__(
        self,
        session: zenoh.Session,
        scenario: Scenario,
        opts: WorldOptions,
        status: Callable[[str], None],
    ):
        self.scenario = scenario
        self.opts = opts
        self.status = status
        self.keys = RunKeys(opts.run)
        self.ticker = Ticker(
            scenario, policy=opts.policy, hold_s=opts.hold_s, on_fault=self.fault_event
        )
        self.world = self.ticker.world
        self.robots = self.world.robot_ids
        self.dt = scenario.sim.dt
        self.inbox = Inbox()
        self.stats = WorldStats()
        self.events: list[dict[str, Any]] = []
        self.alive: set[str] = set()
        # Robots whose token has appeared at least once: a start-up timeout tells an agent
        # that never reached the bus from one that came and went.
        self.ever_alive: set[str] = set()
        self.responsive: set[str] = set(self.robots)
        self.gains: dict[str, GainsMsg] = {}
        self.started = False
        self.failed: str | None = None
        self.fresh: dict[str, Command] = {}
        self.recorder_present = False

        self.channel = self.ticker.channel
        self.frozen: set[str] = set()
        # This tick's valid deliveries (robot -> measurement tick) and the awaited subset.
        self.delivered: dict[str, int] = {}
        self.awaited: set[str] = set()
        self.newest_cmd: dict[str, int] = {}
        self.braking: dict[str, bool] = {}
        self.acks: list[str] = []
        self.ctl_queue: list[zenoh.Query] = []

        self.bus = _WorldBus(session, self.keys, self.robots, self.inbox)
        self.traj = self.ticker.trajectory
        if opts.process_faults:
            threading.Thread(target=self._read_acks, daemon=True).start()

    # ------------------------------------------------------------------ bus helpers

    def event(self, kind: str, robot: str | None, detail: str) -> None:
        k = self.world.k
        detail = detail[:MAX_DETAIL_CHARS]
        self.bus.event_pub.put(self.bus.event_payload(self.keys.events, k, kind, robot, detail))
        self.stats.published[self.keys.events] += 1
        self.events.append({"k": k, "kind": kind, "robot": robot, "detail": detail})
        log.info("event %s robot=%s k=%d: %s", kind, robot, k, detail)

    def fault_event(self, ev: FaultEvent) -> None:
        """Publish one applied fault on ``faults`` (called by the channel)."""
        key = self.keys.faults
        msg = FaultMsg(
            run=self.opts.run,
            seq=self.bus.next_seq(key),
            k=ev.k,
            link=ev.link,
            fault=ev.fault,
            action=ev.action,
            msg_k=ev.msg_k,
            detail=ev.detail,
        )
        self.bus.fault_pub.put(encode(msg))
        self.stats.published[key] += 1

    # ------------------------------------------------------------------ phases

    def wait_for_agents(self) -> float:
        t0 = time.monotonic()
        deadline = t0 + self.opts.startup_timeout_s
        expected = set(self.robots)

        def ready() -> bool:
            agents = expected <= self.alive and expected <= set(self.gains)
            return agents and (self.recorder_present or not self.opts.expect_recorder)

        while not ready():
            left = deadline - time.monotonic()
            if left <= 0.0:
                lacking = startup_shortfall(
                    expected,
                    self.alive,
                    self.ever_alive,
                    self.gains,
                    recorder_missing=self.opts.expect_recorder and not self.recorder_present,
                )
                raise StartupTimeout(
                    f"start-up timed out after {self.opts.startup_timeout_s:g} s: {lacking}"
                )
            self.drain(left)
        return time.monotonic() - t0

    def write(self, report: dict[str, Any]) -> None:
        """Write ``trajectory.npz`` and ``world.json`` to the output directory, if any."""
        if self.opts.out_dir is None:
            return
        self.opts.out_dir.mkdir(parents=True, exist_ok=True)
        path = self.opts.out_dir / "trajectory.npz"
        try:
            self.traj.save(path)
            path = self.opts.out_dir / "world.json"
            path.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
        except OSError as exc:
            # A full disk raises from inside numpy or a write with no file name: name it.
            exc.filename = exc.filename or str(path)
            raise

    def report(self, wall: float, startup_wait: float) -> dict[str, Any]:
        """The world report (``world.json``) as it stands."""
        return world_report(
            self.opts,
            self.stats,
            wall=wall,
            startup_wait=startup_wait,
            gains=self.gains,
            saturations={r: self.world.saturations(r).to_dict() for r in self.robots},
            faults=self.channel.counts(),
            events=self.events,
            failed=self.failed,
        )


def startup_shortfall(
    expected: Collection[str],
    alive: Collection[str],
    ever_alive: Collection[str],
    gains: Collection[str],
    *,
    recorder_missing: bool,
) -> str:
    """What the world still lacks when its start-up wait ends, for the error message.

    Agents whose token it never saw (``no agent for …``), those whose token appeared and
    went again (``the agent of … left before the start``: it reached the bus, then ended
    or lost its session), those present without gains, and the recorder.
    """
    missing = set(expected) - set(alive)
    never = sorted(missing - set(ever_alive))
    gone = sorted(missing & set(ever_alive))
    no_gains = sorted((set(expected) & set(alive)) - set(gains))
    parts = []
    if never:
        parts.append("no agent for " + ", ".join(never))
    if gone:
        parts.append("the agent of " + ", ".join(gone) + " left before the start")
    if no_gains:
        parts.append("no gains from " + ", ".join(no_gains))
    if recorder_missing:
        parts.append("no recorder")
    return "; ".join(parts)


def serve(
    conf: zenoh.Config,
    scenario: Scenario,
    opts: WorldOptions,
    status: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """Run the world for ``scenario`` on the bus configured by ``conf``.

    Parameters
    ----------
    conf : zenoh.Config
        Session configuration (listen endpoints etc.), see :mod:`platoon.tools.bus.config`.
    scenario : Scenario
        The validated scenario.
    opts : WorldOptions
        Clock, deadlines, policy, output directory.
    status : callable
        Called with one-word status lines (``ready``, ``running``, ``finished``) for a
        launcher to follow.

    Returns
    -------
    dict
        The world report (also written to ``out_dir/world.json``).

    Raises
    ------
    WorldFailure
        Start-up timeout (naming the missing agents), abort policy, or a failed step.
    """
    if opts.clock not in CLOCKS:
        raise WorldFailure(f"clock must be one of {CLOCKS}, got {opts.clock!r}")
    if opts.policy not in POLICIES:
        raise WorldFailure(f"policy must be one of {POLICIES}, got {opts.policy!r}")
    with zenoh.open(conf) as session:
        server = _WorldServer(session, scenario, opts, status)
        t0 = time.perf_counter()
        startup_wait = 0.0
        try:
            status("ready")
            startup_wait = server.wait_for_agents()
            server.started = True
            server.event("start", None, f"{len(server.robots)} agents present; clock {opts.clock}")
            status("running")
            freeze_startup_heap()
            t0 = time.perf_counter()
            if opts.clock == "lockstep":
                server.run_lockstep()
            else:
                server.run_realtime()
            wall = time.perf_counter() - t0
            server.ticker.record_final_state()
            server.publish_states(server.world.k)
            server.event("stop", None, f"finished after {server.world.k} ticks")
            server.wait_for_agents_to_leave()
            server.apply_live_faults(refuse="the run has ended")
            report = server.report(wall, startup_wait)
            server.write(report)
            status("finished")
            return report
        except WorldFailure as exc:
            # Agents leave on "stop" rather than waiting for the world's token to vanish;
            # the partial record is kept for diagnosis.
            server.failed = str(exc)
            server.ticker.flush_records()
            server.event("stop", None, f"failed: {exc}")
            server.apply_live_faults(refuse="the run has failed")
            server.write(server.report(time.perf_counter() - t0, startup_wait))
            raise
        finally:
            server.bus.close()
