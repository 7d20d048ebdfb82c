"""The agent process: one robot's controller on the bus.

Start-up: fetch the scenario from the world (checking it equals the file given, if any),
solve this robot's gains, publish them on ``agent/<robot>/gains`` (and serve them to
queries), subscribe to ``meas/<robot>``, and only then declare the liveliness token
``alive/agent/<robot>``: the world starts tick 0 when every token is present.

Loop: one reply on ``cmd/<robot>`` per measurement, computed from that measurement alone
(the controllers are fully decentralised). A follower whose controller takes its
predecessor's command (vehicle-to-vehicle, docs/controllers.md) also reads the
predecessor's ``cmd`` key, and answers a measurement once it holds the predecessor's answer
to the measurement the world handed the predecessor at the same tick (``lead_k``; or that
agent is not alive, or :data:`LEAD_WAIT_S` passed). The agent exits when the world announces the
end of the run, or reports the world's loss when its token disappears first.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from platoon.agents.build import Controller, build_controller
from platoon.protocol.bus import CMD_QOS, DATA_QOS, Inbox
from platoon.protocol.constants import DEFAULT_DEADLINE_S, DEFAULT_FETCH_TIMEOUT_S
from platoon.protocol.discovery import NoWorld, fetch_scenario
from platoon.protocol.errors import PlatoonError
from platoon.protocol.heap import freeze_startup_heap
from platoon.protocol.keys import RunKeys, check_run_id
from platoon.protocol.scenario import Scenario
from platoon.protocol.wire import (
    MAX_DETAIL_CHARS,
    CmdMsg,
    EventMsg,
    GainsMsg,
    MeasMsg,
    ProtocolError,
    decode_cmd,
    decode_event,
    decode_meas,
    encode,
)

__all__ = ["AgentFailure", "AgentOptions", "NoWorld", "WorldLost", "fetch_scenario", "serve"]


log = logging.getLogger("platoon.agent")

#: Longest wall time a follower waits for its predecessor's command, s: the world's own
#: lockstep deadline, so that a predecessor the world still waits for is waited for too.
#: The world names the newest measurement the predecessor was handed
#: (``Measurement.lead_k``), so the wait ends when that answer arrives; this bound only
#: matters when the predecessor's agent hangs or dies without a word, and running into it
#: publishes a ``late_lead`` event.
LEAD_WAIT_S = DEFAULT_DEADLINE_S

_LEAD_TAGS = ("lead", "lead_alive")


class AgentFailure(PlatoonError, RuntimeError):
    """The agent could not start or lost its world; the message says why."""


class WorldLost(AgentFailure):
    """The world's liveliness token disappeared before it announced the end of the run."""


@dataclass(frozen=True)
class AgentOptions:
    """How an agent runs.

    Attributes
    ----------
    robot : str
        Which robot of the scenario this agent controls.
    run : str or None
        Run id; None asks the bus and requires exactly one run to answer.
    fetch_timeout_s : float
        Wall time to wait for the world's scenario and liveliness.
    controller : str or None
        A controller reference that overrides the robot's (``--controller``).
    """

    robot: str
    run: str | None = None
    fetch_timeout_s: float = DEFAULT_FETCH_TIMEOUT_S
    controller: str | None = None


class _Agent:
    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        scenario: Scenario,
        controller: Controller,
        startup_s: float,
    ):
        self.session = session
        self.run = run
        self.keys = RunKeys(run)
        self.robot = controller.robot
        self.step = controller.step
        self.lead = controller.lead
        self.follows = controller.follows
        self.lead_k = -1  # tick of the predecessor's newest command
        self.lead_gone = False  # the predecessor's token disappeared (during a wait)
        self.backlog: deque[tuple[str, Any]] = deque()
        self.stopped = False
        self.inbox = Inbox()
        self.seq_cmd = 0
        self.rejected = 0
        self.stale = 0  # duplicates and overtaken measurements, discarded
        self.last_k = -1  # tick of the newest measurement answered
        self.world_seen = False
        key = self.keys.gains(self.robot)
        d = controller.design
        self.gains_payload = encode(
            GainsMsg(
                run=run,
                seq=0,
                k=0,
                robot=self.robot,
                method=d.method,
                K=tuple(tuple(r) for r in d.K.tolist()),
                P=tuple(tuple(r) for r in d.P.tolist()),
                certificate=d.certificate.to_dict(),
                startup_s=startup_s,
                law=controller.law.declared_law,
            )
        )
        self.cmd_pub = session.declare_publisher(self.keys.cmd(self.robot), **CMD_QOS)
        self.gains_pub = session.declare_publisher(key, **DATA_QOS)
        self.event_pub = session.declare_publisher(self.keys.agent_events(self.robot), **DATA_QOS)
        self.seq_event = 0
        self.gains_q = session.declare_queryable(key, self.inbox.sink("gains_query"))
        self.meas_sub = session.declare_subscriber(
            self.keys.meas(self.robot), self.inbox.sink("meas")
        )
        self.event_sub = session.declare_subscriber(self.keys.events, self.inbox.sink("event"))
        self.lead_subs: list[Any] = []
        if self.lead is not None and self.follows is not None:
            self.lead_subs = [
                session.declare_subscriber(self.keys.cmd(self.follows), self.inbox.sink("lead")),
                session.liveliness().declare_subscriber(
                    self.keys.alive_agent(self.follows), self.inbox.sink("lead_alive"), history=True
                ),
            ]
        self.world_sub = session.liveliness().declare_subscriber(
            self.keys.alive_world, self.inbox.sink("world"), history=True
        )
        self.gains_pub.put(self.gains_payload)
        self.token = session.liveliness().declare_token(self.keys.alive_agent(self.robot))

    def close(self) -> None:
        for entity in (self.token, self.meas_sub, self.event_sub, self.world_sub, self.gains_q):
            entity.undeclare()
        for sub in self.lead_subs:
            sub.undeclare()

    def reject(self, key: str, reason: str) -> None:
        """Count a message this agent refused, and publish why (the recorder keeps it)."""
        self.rejected += 1
        log.warning("rejected a message on %s: %s", key, reason)
        self._event("rejected", f"{key}: {reason}")

    def _event(self, kind: str, detail: str) -> None:
        msg = EventMsg(
            run=self.run,
            seq=self.seq_event,
            k=max(self.last_k, 0),
            kind=kind,
            robot=self.robot,
            detail=detail[:MAX_DETAIL_CHARS],
        )
        self.seq_event += 1
        self.event_pub.put(encode(msg))

    def _newest_measurement(
        self, first: zenoh.Sample
    ) -> tuple[MeasMsg | None, list[tuple[str, Any]]]:
        """The newest valid measurement among ``first`` and those already queued.

        In lockstep at most one measurement is ever queued, so this answers every one.
        An agent that fell behind (it was frozen, or the machine is overloaded) answers
        only its newest measurement: replies to older ticks would be stale on arrival.
        The predecessor's commands taken from the inbox meanwhile are handed over at once
        (they count before the step); the other items are returned in order.
        """
        newest: MeasMsg | None = None
        others: list[tuple[str, Any]] = []
        sample: Any = first
        while sample is not None:
            msg = self._fresh(sample)
            if msg is not None and (newest is None or msg.k > newest.k):
                newest = msg
            sample = None
            while (got := self.inbox.get(0.0)) is not None:
                if got[0] == "meas":
                    sample = got[1]
                    break
                if got[0] in _LEAD_TAGS:
                    self._handle(*got)  # never the end of the run
                else:
                    others.append(got)
        return newest, others

    def _fresh(self, sample: Any) -> MeasMsg | None:
        """``sample`` decoded, or None: rejected (and published why), or stale (counted).

        A measurement no newer than the last one answered (a duplicate, or one that a
        newer one overtook on the link) is discarded, as a frame counter would.
        """
        try:
            msg = decode_meas(sample.payload.to_bytes(), run=self.run, robot=self.robot)
        except ProtocolError as exc:
            self.reject(str(sample.key_expr), str(exc))
            return None
        if msg.k <= self.last_k:
            self.stale += 1
            return None
        return msg

    def _handle(self, tag: str, item: Any) -> bool:
        """Handle one non-measurement item; True when the run has stopped."""
        if tag == "event":
            try:
                ev = decode_event(item.payload.to_bytes(), run=self.run)
            except ProtocolError as exc:
                self.reject(str(item.key_expr), str(exc))
                return False
            return ev.kind == "stop"
        if tag == "lead":
            try:
                cmd = decode_cmd(item.payload.to_bytes(), run=self.run, robot=self.follows)
            except ProtocolError as exc:
                self.reject(str(item.key_expr), str(exc))
                return False
            if cmd.cmd.k > self.lead_k and self.lead is not None:
                self.lead_k = cmd.cmd.k
                self.lead(cmd.cmd)
            return False
        if tag == "lead_alive":
            self.lead_gone = item.kind == zenoh.SampleKind.DELETE
            return False
        if tag == "world":
            if item.kind == zenoh.SampleKind.PUT:
                self.world_seen = True
            elif self.world_seen:
                raise WorldLost(
                    f"the world of run {self.run} disappeared before the end of the run"
                )
        elif tag == "gains_query":
            with item:
                item.reply(self.keys.gains(self.robot), self.gains_payload)
        return False

    def _next(self, wait: float | None) -> tuple[str, Any] | None:
        """The next item: one set aside while waiting for the predecessor, else the inbox's."""
        if self.backlog:
            return self.backlog.popleft()
        return self.inbox.get(wait)

    def _await_lead(self, k: int) -> None:
        """Wait until the predecessor's command answering tick ``k`` has been handed over.

        The world said the predecessor was handed tick ``k`` and will answer it, so the
        wait trusts that (a restarted predecessor's token may not have reached this agent
        yet). It gives up when the predecessor's token disappears during the wait, when the
        run stops, when a measurement newer than the one being answered arrives (it is kept
        for the main loop; stale and invalid ones are discarded), or after
        :data:`LEAD_WAIT_S`.
        """
        give_up = time.monotonic() + LEAD_WAIT_S
        self.lead_gone = False
        while self.lead_k < k and not (self.lead_gone or self.stopped):
            got = self.inbox.get(max(0.0, give_up - time.monotonic()))
            if got is None:
                detail = f"no command of {self.follows} for tick {k} within {LEAD_WAIT_S:g} s"
                log.warning("%s", detail)
                self._event("late_lead", detail)
                return
            if got[0] == "meas":
                # A newer one ends the wait (the main loop answers it); a stale or invalid
                # one is discarded here, as the main loop would.
                if self._fresh(got[1]) is not None:
                    self.backlog.append(got)
                    return
                continue
            self.stopped |= self._handle(*got)

    def loop(self, world_timeout_s: float) -> int:
        """Serve until the run stops; return the number of commands sent.

        Raises :class:`WorldLost` if the world's token disappears before its ``stop``
        event, or is not seen at all within ``world_timeout_s`` (it vanished while this
        agent was solving its gains).
        """
        give_up = time.monotonic() + world_timeout_s
        while True:
            wait = None if self.world_seen else max(0.0, give_up - time.monotonic())
            got = self._next(wait)
            if got is None:
                if not self.world_seen and time.monotonic() >= give_up:
                    raise WorldLost(f"the world of run {self.run} is gone (no liveliness token)")
                continue
            tag, item = got
            others: list[tuple[str, Any]] = []
            if tag == "meas":
                msg, others = self._newest_measurement(item)
                if msg is not None:
                    self.last_k = msg.k
                    if self.lead is not None:
                        self._await_lead(msg.meas.lead_k)
                    cmd = self.step(msg.meas)
                    self.cmd_pub.put(encode(CmdMsg(run=self.run, seq=self.seq_cmd, cmd=cmd)))
                    self.seq_cmd += 1
            else:
                others = [(tag, item)]
            for other in others:
                self.stopped |= self._handle(*other)
            if self.stopped:
                return self.seq_cmd


def serve(
    conf: zenoh.Config,
    opts: AgentOptions,
    scenario: Scenario | None,
    status: Callable[[str], None] = lambda line: None,
) -> int:
    """Run one agent until the world stops the run.

    Parameters
    ----------
    conf : zenoh.Config
        Session configuration (connect endpoint etc.), see :mod:`platoon.tools.bus.config`.
    opts : AgentOptions
        Robot id, run id, timeouts.
    scenario : Scenario or None
        The scenario; None fetches it from the world's queryable.
    status : callable
        Called with status lines for a launcher to follow: ``startup session=S fetch=S
        design=S`` (wall seconds to open the session, to fetch the scenario and to build
        the controller with its LMI design), then ``ready``, and ``done: …`` at the end.

    Returns
    -------
    int
        Number of commands sent.

    Raises
    ------
    AgentFailure
        No world, several runs, or the world disappeared mid-run.
    platoon.protocol.errors.DesignError
        The robot's LMI design is infeasible (the message names the robot).
    """
    t0 = time.perf_counter()
    if opts.run is not None:
        check_run_id(opts.run)
    with zenoh.open(conf) as session:
        t_session = time.perf_counter()
        run, served = fetch_scenario(session, opts.run, opts.fetch_timeout_s)
        t_fetch = time.perf_counter()
        if scenario is None:
            scenario = served
        elif scenario != served:
            raise AgentFailure(
                f"scenario {scenario.source} differs from the one the world of run {run} serves "
                f"({served.source}); pass the same file and overrides, or none"
            )
        try:
            scenario.robot(opts.robot)
        except KeyError:
            ids = ", ".join(r.id for r in scenario.robots)
            raise AgentFailure(
                f"robot {opts.robot!r} is not in scenario {scenario.name!r} (ids: {ids})"
            ) from None
        controller = build_controller(scenario, opts.robot, opts.controller)
        t_design = time.perf_counter()
        agent = _Agent(session, run, scenario, controller, t_design - t0)
        try:
            freeze_startup_heap()
            # Where the start-up went (the launcher puts it in summary.json's "agents").
            status(
                f"startup session={t_session - t0:.4f} fetch={t_fetch - t_session:.4f} "
                f"design={t_design - t_fetch:.4f}"
            )
            status("ready")
            sent = agent.loop(opts.fetch_timeout_s)
            status(f"done: {sent} commands, {agent.rejected} rejected, {agent.stale} stale")
            return sent

        finally:
            agent.close()
