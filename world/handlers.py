"""The world process's inbox: every bus item the main loop handles, and live faults.

A mixin of the world server (:mod:`platoon.world.process`): its methods use the server's
state. Nothing here runs in a Zenoh callback; the callbacks only fill the inbox.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from platoon.protocol.wire import (
    CmdMsg,
    GainsMsg,
    ProtocolError,
    ScenarioMsg,
    decode,
    encode,
)
from platoon.world.live_faults import Outcome, apply_request
from platoon.world.world import Status

__all__ = ["BusHandlers"]

M = TypeVar("M", CmdMsg, GainsMsg)


class BusHandlers:
    """Commands, liveliness, gains, scenario queries, launcher acks and live faults."""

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

    def _receive(
        self, sample: zenoh.Sample, cls: type[M], robot_of: Callable[[str], str]
    ) -> tuple[str, str, M] | None:
        """Count a sample and decode it as ``cls`` for the robot its key names.

        Returns ``(key, robot, message)``.

        What names no robot of this world, or does not decode, is rejected (counted, with
        an event) and gives None.
        """
        key = str(sample.key_expr)
        self.stats.received[key] += 1
        robot = robot_of(key)
        if robot not in self.world.index:
            self.reject(key, f"unknown robot {robot!r}")
            return None
        try:
            msg = decode(cls, sample.payload.to_bytes(), run=self.opts.run, robot=robot)
            return key, robot, msg
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return None

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        got = self._receive(sample, CmdMsg, self.keys.last_segment)
        if got is None:
            return
        key, robot, msg = got
        k = self.world.k
        if self.world.status is not Status.RUNNING:
            return
        if msg.k > k:
            self.reject(key, f"future tick {msg.k} (current {k})")
            return
        # Every reply is recorded as sent, whether the clock takes it or not (a second
        # reply to one measurement is a fault of the agent's: docs/verdicts.md).
        self.ticker.record_replies((msg.cmd,))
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
            self.ever_alive.add(robot)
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
        got = self._receive(sample, GainsMsg, self.keys.gains_robot)
        if got is None:
            return
        _, robot, msg = got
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

    def drain_pending(self) -> None:
        """Handle everything already in the inbox without waiting.

        Called at every tick, so tokens, queries and late commands are seen even on ticks
        where no agent is awaited.
        """
        while self.drain(0.0):
            pass

    def apply_live_faults(self, refuse: str | None = None) -> None:
        """Apply the live fault requests received since the last tick boundary."""
        queue, self.ctl_queue = self.ctl_queue, []
        for query in queue:
            self._on_fault_ctl(query, refuse)

    def _on_fault_ctl(self, query: zenoh.Query, refuse: str | None = None) -> None:
        """A live fault request: apply it at this tick boundary and reply how it went."""
        k = self.world.k
        if refuse is not None:
            outcome = Outcome(False, f"fault: {refuse}")
        else:
            payload = None if query.payload is None else query.payload.to_bytes()
            outcome = apply_request(
                payload,
                run=self.opts.run,
                k=k,
                dt=self.dt,
                robots=self.world.index,
                channel=self.channel,
            )
        if outcome.record or not outcome.ok:
            recorded = "live_fault" if outcome.ok else "live_fault_rejected"
            self.event(recorded, None, outcome.detail)
        # The reply, then a list's faults one per reply (each within an event's detail
        # limit); the client orders them by seq and checks their count.
        replies = [("ok" if outcome.ok else "error", outcome.detail)]
        replies += [("fault", text) for text in outcome.faults]
        with query:
            for kind, detail in replies:
                key = self.keys.control_fault
                query.reply(key, self.bus.event_payload(key, k, kind, None, detail))
