"""The world process's process faults: kill, restart, freeze and thaw an agent.

A mixin of the world server (:mod:`platoon.world.process`). With ``process_faults`` (set by
``platoon run``, which owns the agent processes) the world asks its launcher, by a status
line ``fault <action> <robot>``, to act at the scheduled tick and, in lockstep, waits for
the launcher's ``ack`` on stdin and for the effect, so sim time stands still meanwhile.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from platoon.world.errors import WorldFailure
from platoon.world.schedule import ProcessAction

__all__ = ["ProcessFaults"]


class ProcessFaults:
    """The scheduled process faults of a run, carried out through the launcher."""

    def _read_acks(self) -> None:
        """Feed the launcher's acknowledgements (stdin lines) into the inbox."""
        put = self.inbox.sink("ack")
        for line in sys.stdin:
            put(line.strip())
        put("")  # end of file: the launcher is gone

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
