"""The world process's clocks: the lockstep and realtime loops, and each tick's bus traffic.

A mixin of the world server (:mod:`platoon.world.process`). Each tick goes through the one
tick (:class:`platoon.world.ticker.Ticker`); this module publishes its measurements and
states, waits for or times the agents' commands, and counts what the loss policy did.
"""

from __future__ import annotations

import logging
import math
import time

from platoon.protocol.errors import StepContractError
from platoon.protocol.progress import WorldProgress
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD
from platoon.protocol.wire import MeasMsg, StateMsg, encode
from platoon.world.actuator import PolicyAbort
from platoon.world.channel import FAULT_ACTIONS, Item
from platoon.world.errors import WorldFailure
from platoon.world.ticker import Resolved
from platoon.world.world import Status

__all__ = ["Clocks"]

log = logging.getLogger("platoon.world")

#: Wall seconds the world waits, after ``stop``, for the agents to leave.
LEAVE_TIMEOUT_S = 5.0

#: Wall seconds between two ``progress`` status lines (a launcher's progress bar).
PROGRESS_S = 0.5


class Clocks:
    """Measurements out, commands in, one step: lockstep or on the wall clock."""

    def publish_meas(self) -> None:
        """Send this tick's measurements over the links; publish what arrives now."""
        self.delivered = {}
        self.awaited = set()
        # What arrives for a robot without an agent (lost or killed) is dropped unread.
        answering = self.responsive.__contains__
        for reading in self.ticker.measure(
            self.alive.__contains__, lambda r: answering(r) and r not in self.frozen
        ):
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

    def progress(self, now: float) -> None:
        """Print a ``progress`` status line if :data:`PROGRESS_S` has passed.

        ``progress k=<tick>/<ticks> misses=<deadline misses> faults=<messages a fault
        dropped, delayed, duplicated, reordered or corrupted>``, for a launcher to show.
        The loops print one more at the end of the run (``now = inf``), so every run has
        a last line with its totals.
        """
        if now < self.next_progress:
            return
        self.next_progress = now + PROGRESS_S
        misses = sum(self.stats.deadline_misses.values())
        faults = sum(
            n
            for counts in self.channel.counts().values()
            for action, n in counts.items()
            if action in FAULT_ACTIONS
        )
        self.status(WorldProgress(self.world.k, self.traj.ticks, misses, faults).status)

    def run_lockstep(self) -> None:
        self.next_progress = time.monotonic() + PROGRESS_S
        while self.world.status is Status.RUNNING:
            self.tick_lockstep()
            self.progress(time.monotonic())
        self.progress(math.inf)

    def run_realtime(self) -> None:
        t0 = time.monotonic()
        self.next_progress = t0 + PROGRESS_S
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
            self.progress(woke)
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
        self.progress(math.inf)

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
