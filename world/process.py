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
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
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
from platoon.protocol.errors import PlatoonError, StepContractError
from platoon.protocol.heap import freeze_startup_heap
from platoon.protocol.keys import RunKeys
from platoon.protocol.messages import Command
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD
from platoon.protocol.wire import (
    MAX_DETAIL_CHARS,
    EventMsg,
    FaultMsg,
    GainsMsg,
    MeasMsg,
    ProtocolError,
    ScenarioMsg,
    StateMsg,
    decode_cmd,
    decode_gains,
    encode,
)
from platoon.world.actuator import PolicyAbort
from platoon.world.channel import FaultEvent, Item
from platoon.world.live_faults import apply_request
from platoon.world.report import WorldStats, world_report
from platoon.world.schedule import ProcessAction
from platoon.world.ticker import Resolved, Ticker
from platoon.world.world import Status

__all__ = ["StartupTimeout", "WorldFailure", "WorldOptions", "serve"]

log = logging.getLogger("platoon.world")

#: Wall seconds the world waits, after ``stop``, for the agents to leave.
LEAVE_TIMEOUT_S = 5.0


class WorldFailure(PlatoonError, RuntimeError):
    """The world could not start or complete its run; the message says why."""


class StartupTimeout(WorldFailure):
    """Not every agent came up in time; the message names the missing ones."""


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


class _WorldServer:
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
        # A refused message's key or reason may be long; the event must stay decodable.
        detail = detail[:MAX_DETAIL_CHARS]
        msg = EventMsg(
            run=self.opts.run,
            seq=self.bus.next_seq(self.keys.events),
            k=k,
            kind=kind,
            robot=robot,
            detail=detail,
        )
        self.bus.event_pub.put(encode(msg))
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

    def _read_acks(self) -> None:
        """Feed the launcher's acknowledgements (stdin lines) into the inbox."""
        put = self.inbox.sink("ack")
        for line in sys.stdin:
            put(line.strip())
        put("")  # end of file: the launcher is gone

    def reject(self, key: str, reason: str) -> None:
        self.stats.rejected[key] += 1
        self.stats.rejection_reasons[reason.split(":")[0]] += 1
        self.event("rejected", None, f"{key}: {reason}")

    def handle(self, tag: str, item: Any) -> None:
        """Process one inbox item (never called from a Zenoh callback)."""
        if tag == "cmd":
            self._on_cmd(item)
        elif tag == "alive":
            self._on_alive(item)
        elif tag in ("gains", "gains_reply"):
            self._on_gains(tag, item)
        elif tag == "scenario_query":
            self._on_scenario_query(item)
        elif tag == "fault_ctl":
            self.ctl_queue.append(item)  # applied at the next tick boundary
        elif tag == "ack":
            if self.opts.clock == "lockstep":
                self.acks.append(item)  # _wait_ack consumes it
            elif not item.endswith(" ok"):
                self.event("process_fault", None, f"the launcher reported: {item or 'EOF'}")
        elif tag == "recorder":
            self.recorder_present = item.kind == zenoh.SampleKind.PUT
            if self.started and not self.recorder_present:
                self.event("recorder_lost", None, "the recorder's liveliness token disappeared")

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        self.stats.received[key] += 1
        robot = self.keys.last_segment(key)
        if robot not in self.world.index:
            self.reject(key, f"unknown robot {robot!r}")
            return
        try:
            msg = decode_cmd(sample.payload.to_bytes(), run=self.opts.run, robot=robot)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return
        k = self.world.k
        if self.world.status is not Status.RUNNING:
            return
        if msg.k > k:
            self.reject(key, f"future tick {msg.k} (current {k})")
            return
        if self.opts.clock == "realtime":
            # Any newer reply enters the link at its arrival tick (zero-order hold).
            if msg.k > self.newest_cmd.get(robot, -1):
                self.newest_cmd[robot] = msg.k
                if msg.k == self.delivered.get(robot):
                    self.fresh[robot] = msg.cmd
                self.ticker.send_command(msg.cmd)
            else:
                self.stats.stale[robot] += 1
            return
        if msg.k == self.delivered.get(robot) and robot not in self.fresh:
            self.fresh[robot] = msg.cmd
            if robot not in self.responsive:
                self.responsive.add(robot)
                self.event("agent_responsive", robot, f"answered tick {msg.k} again")
        else:
            # Lockstep takes only the reply to this tick's delivery, so that the run does
            # not depend on when a late reply happens to arrive.
            self.stats.stale[robot] += 1
            if robot not in self.responsive and robot in self.alive:
                # It is catching up: wait for it again from the next tick.
                self.responsive.add(robot)
                self.event("agent_responsive", robot, f"answered stale tick {msg.k} at tick {k}")

    def _on_alive(self, sample: zenoh.Sample) -> None:
        robot = self.keys.last_segment(str(sample.key_expr))
        if robot not in self.world.index:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            if robot in self.alive:
                return
            self.alive.add(robot)
            self.responsive.add(robot)
            if self.started:
                self.event("agent_joined", robot, "liveliness token appeared")
            self.bus.session.get(
                self.keys.gains(robot), self.inbox.sink("gains_reply"), timeout=10.0
            )
        else:
            if robot not in self.alive:
                return
            self.alive.discard(robot)
            self.fresh.pop(robot, None)
            self.event("agent_lost", robot, "liveliness token disappeared")
            if not self.started:
                # A replacement agent may solve different gains: fetch them again.
                self.gains.pop(robot, None)

    def _on_gains(self, tag: str, item: Any) -> None:
        if tag == "gains_reply":
            if item.ok is None:
                return
            sample = item.ok
        else:
            sample = item
        key = str(sample.key_expr)
        self.stats.received[key] += 1
        robot = self.keys.gains_robot(key)
        if robot not in self.world.index:
            self.reject(key, f"unknown robot {robot!r}")
            return
        try:
            msg = decode_gains(sample.payload.to_bytes(), run=self.opts.run, robot=robot)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return
        if robot in self.gains and self.started and self.gains[robot].K != msg.K:
            self.event("gains_changed", robot, "a restarted agent published different gains")
        self.gains.setdefault(robot, msg)

    def _on_scenario_query(self, query: zenoh.Query) -> None:
        reply = ScenarioMsg(
            run=self.opts.run,
            seq=self.bus.next_seq(self.keys.scenario),
            k=self.world.k,
            text=self.scenario.text,
            source=str(self.scenario.source),
            seed=self.opts.seed,
            noise_free=self.opts.noise_free,
        )
        with query:
            query.reply(self.keys.scenario, encode(reply))

    def drain(self, timeout: float | None) -> bool:
        """Handle one inbox item, waiting at most ``timeout``; False on timeout."""
        got = self.inbox.get(timeout)
        if got is None:
            return False
        self.handle(*got)
        return True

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
                missing = sorted(expected - self.alive)
                no_gains = sorted((expected & self.alive) - set(self.gains))
                parts = []
                if missing:
                    parts.append("no agent for " + ", ".join(missing))
                if no_gains:
                    parts.append("no gains from " + ", ".join(no_gains))
                if self.opts.expect_recorder and not self.recorder_present:
                    parts.append("no recorder")

                raise StartupTimeout(
                    f"start-up timed out after {self.opts.startup_timeout_s:g} s: "
                    + "; ".join(parts)
                )
            self.drain(left)
        return time.monotonic() - t0

    # ------------------------------------------------------------------ the channel

    def publish_meas(self) -> None:
        """Send this tick's measurements over the links; publish what arrives now."""
        self.delivered = {}
        self.awaited = set()
        # What arrives for a robot without an agent (lost or killed) is dropped unread.
        for reading in self.ticker.measure(self.alive.__contains__):
            robot = reading.robot
            self._publish_meas(robot, reading.item)
            if not reading.valid:
                continue  # the agent's validation rejects it: no reply is due
            self.delivered[robot] = reading.item.msg_k
            if robot in self.responsive and robot not in self.frozen:
                self.awaited.add(robot)
            for extra in reading.extra:
                # Duplicates and overtaken messages: the agent must discard them.
                self._publish_meas(robot, extra)

    def _publish_meas(self, robot: str, item: Item) -> None:
        key = self.keys.meas(robot)
        payload = encode(
            MeasMsg(run=self.opts.run, seq=self.bus.next_seq(key), meas=item.payload)  # type: ignore[arg-type]
        )
        self.bus.meas_pub[robot].put(payload)
        self.stats.published[key] += 1

    def apply(self) -> None:
        """Resolve each robot's command for this tick, integrate, publish the states."""
        k = self.world.k
        try:
            self.ticker.apply(self._on_resolved)
        except (PolicyAbort, StepContractError) as exc:
            raise WorldFailure(str(exc)) from None
        self.publish_states(k)

    def _on_resolved(self, r: Resolved) -> None:
        """Count and announce what the loss policy did to one robot at this tick."""
        robot, applied = r.robot, r.applied
        if r.rejected:
            self.reject(self.keys.cmd(robot), "corrupted by the channel: not finite")
        if applied.mode == FALLBACK_HOLD:
            self.stats.held_ticks[robot] += 1
        elif applied.mode == FALLBACK_BRAKE:
            self.stats.braked_ticks[robot] += 1
        # Single held ticks are routine under random loss (and counted); the events mark
        # braking and the recovery from it.
        if applied.transition == "brake" or (
            applied.transition == "resumed" and self.braking.pop(robot, False)
        ):
            self.braking[robot] = applied.transition == "brake"
            what = (
                f"control resumed at tick {self.world.k}"
                if applied.transition == "resumed"
                else f"{applied.transition} from tick {self.world.k}"
            )
            self.event("policy", robot, what)

    # ------------------------------------------------------------------ process faults

    def process_faults(self) -> None:
        """Carry out the process faults scheduled for this tick (see the module doc)."""
        for act in self.ticker.process_actions():
            self._process_fault(act)

    def _process_fault(self, act: ProcessAction) -> None:
        robot = act.robot
        if not self.opts.process_faults:
            self.event(
                "process_fault",
                robot,
                f"{act.action} skipped: this world has no launcher to carry it out",
            )
            return
        # A killed agent is simply not alive (its token goes); a frozen one is alive but
        # not awaited.
        if act.action == "freeze":
            self.frozen.add(robot)
        elif act.action in ("thaw", "kill"):
            self.frozen.discard(robot)
        self.event("process_fault", robot, f"{act.action} requested")
        self.status(f"fault {act.action} {robot}")
        if self.opts.clock != "lockstep":
            return
        # Lockstep: sim time stands still until the launcher has acted and the effect
        # is visible, so the run does not depend on how long that takes.
        self._wait_ack(act)
        if act.action == "kill":
            self._wait(lambda: robot not in self.alive, self.opts.deadline_s, f"{robot} to go")
        elif act.action == "restart":
            old = self.gains.pop(robot, None)  # wait for the new agent's own gains
            self._wait(
                lambda: robot in self.alive and robot in self.gains,
                self.opts.startup_timeout_s,
                f"{robot} to come back",
            )
            self.responsive.add(robot)
            if old is not None and old.K != self.gains[robot].K:
                self.event("gains_changed", robot, "the restarted agent solved different gains")

    def _wait_ack(self, act: ProcessAction) -> None:
        want = ["ack", act.action, act.robot]

        def matches(line: str) -> bool:
            return line.split()[:3] == want

        self._wait(
            lambda: any(matches(a) or a == "" for a in self.acks),
            self.opts.deadline_s,
            f"the launcher to {act.action} {act.robot}",
        )
        for a in self.acks:
            if matches(a):
                self.acks.remove(a)
                if a.split()[3:] != ["ok"]:
                    self.event("process_fault", act.robot, f"{act.action} failed: {a}")
                return
        raise WorldFailure(f"the launcher is gone (stdin closed) before {act.action} {act.robot}")

    def _wait(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise WorldFailure(f"timed out after {timeout:g} s waiting for {what}")
            self.drain(left)

    # ------------------------------------------------------------------ live faults

    def apply_live_faults(self, refuse: str | None = None) -> None:
        """Apply the live fault requests received since the last tick boundary."""
        queue, self.ctl_queue = self.ctl_queue, []
        for query in queue:
            self._on_fault_ctl(query, refuse)

    def _on_fault_ctl(self, query: zenoh.Query, refuse: str | None = None) -> None:
        """A live fault request: apply it at this tick boundary and reply how it went."""
        k = self.world.k
        if refuse is not None:
            ok, detail = False, f"fault: {refuse}"
        else:
            payload = None if query.payload is None else query.payload.to_bytes()
            ok, detail = apply_request(
                payload,
                run=self.opts.run,
                k=k,
                dt=self.dt,
                robots=self.world.index,
                channel=self.channel,
            )
        self.event("live_fault" if ok else "live_fault_rejected", None, detail)
        reply = EventMsg(
            run=self.opts.run,
            seq=self.bus.next_seq(self.keys.control_fault),
            k=k,
            kind="ok" if ok else "error",
            robot=None,
            detail=detail,
        )
        with query:
            query.reply(self.keys.control_fault, encode(reply))

    def publish_states(self, k: int) -> None:
        traj = self.traj
        final = k >= traj.ticks
        for i, robot in enumerate(self.robots):
            x, y, th, v = traj.state[k, i].tolist()
            key = self.keys.state(robot)
            msg = StateMsg(
                run=self.opts.run,
                seq=self.bus.next_seq(key),
                k=k,
                robot=robot,
                x=x,
                y=y,
                theta=th,
                v=v,
                applied=None if final else (float(traj.cmd[k, i, 0]), float(traj.cmd[k, i, 1])),
                requested=None
                if final
                else (float(traj.requested[k, i, 0]), float(traj.requested[k, i, 1])),
                fallback=0 if final else int(traj.fallback[k, i]),
                age=0 if final else int(traj.age[k, i]),
                tainted=False if final else bool(traj.tainted[k, i]),
            )
            self.bus.state_pub[robot].put(encode(msg))
            self.stats.published[key] += 1

    def drain_pending(self) -> None:
        """Handle everything already in the inbox without waiting.

        Called at every tick, so tokens, queries and late commands are seen even on ticks
        where no agent is awaited.
        """
        while self.drain(0.0):
            pass

    def tick_lockstep(self) -> None:
        self.fresh = {}
        # Replies handled before this tick's deliveries answer an earlier tick: stale.
        self.delivered = {}
        self.awaited = set()
        self.drain_pending()
        self.apply_live_faults()
        self.process_faults()
        sent = time.perf_counter_ns()
        self.publish_meas()
        deadline = time.monotonic() + self.opts.deadline_s
        while True:
            # Only robots that were delivered a measurement this tick can answer.
            awaiting = (self.awaited & self.alive & self.responsive) - set(self.fresh)
            if not awaiting:
                break
            left = deadline - time.monotonic()
            if left <= 0.0 or not self.drain(left):
                if time.monotonic() < deadline:
                    continue
                for robot in sorted(awaiting):
                    self.stats.deadline_misses[robot] += 1
                    self.responsive.discard(robot)
                    self.event(
                        "deadline_miss",
                        robot,
                        f"no command for tick {self.world.k} within "
                        f"{self.opts.deadline_s:g} s; not awaited until it answers",
                    )
                break
        self.stats.round_trip_ns.append(time.perf_counter_ns() - sent)
        for robot in self.robots:
            cmd = self.fresh.get(robot)
            if cmd is not None:
                self.ticker.send_command(cmd)
        self.apply()

    def run_lockstep(self) -> None:
        while self.world.status is Status.RUNNING:
            self.tick_lockstep()

    def run_realtime(self) -> None:
        t0 = time.monotonic()
        self.fresh = {}
        self.apply_live_faults()
        self.process_faults()
        self.publish_meas()
        while self.world.status is Status.RUNNING:
            k = self.world.k
            due = t0 + (k + 1) * self.dt
            while True:
                left = due - time.monotonic()
                if left <= 0.0:
                    break
                self.drain(left)
            woke = time.monotonic()
            self.stats.jitter.append(woke - due)
            for robot in sorted(self.awaited - set(self.fresh)):
                self.stats.deadline_misses[robot] += 1
            # Replies already entered their links as they arrived (see _on_cmd); a robot
            # whose reply is late keeps its last command, within the hold time.
            self.apply()
            self.fresh = {}
            if self.world.status is Status.RUNNING:
                self.apply_live_faults()
                self.process_faults()
                self.publish_meas()

    def wait_for_agents_to_leave(self) -> None:
        """After ``stop``, let the agents leave before the world's token disappears.

        Otherwise an agent could see the token vanish before the ``stop`` event (they
        travel on different keys) and report the world as lost.
        """
        deadline = time.monotonic() + LEAVE_TIMEOUT_S
        while self.alive:
            left = deadline - time.monotonic()
            if left <= 0.0:
                log.warning("agents still present after stop: %s", ", ".join(sorted(self.alive)))
                return
            self.drain(left)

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
            server.event("stop", None, f"failed: {exc}")
            server.apply_live_faults(refuse="the run has failed")
            server.write(server.report(time.perf_counter() - t0, startup_wait))
            raise
        finally:
            server.bus.close()
