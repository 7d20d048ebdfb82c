"""The world: every robot's plant and sensors behind one explicit step contract.

The contract (style.md, Principle 1; modelled on Webots' ``step`` and scipy's
``OdeSolver``):

1. :meth:`World.measure` returns the measurements of tick ``k``, once per tick.
2. :meth:`World.step` takes exactly one :class:`~platoon.protocol.messages.Command` per robot,
   each answering tick ``k``, applies them over ``[t_k, t_{k+1})`` (zero-order hold)
   in robot-id order, and returns the new :class:`StepStatus`.
3. After the last tick the status is ``finished``; after a rejected step it is
   ``failed``. Stepping in either state, measuring twice, or stepping before measuring
   raises :class:`~platoon.protocol.errors.StepContractError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from platoon.protocol.errors import StepContractError
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import Scenario
from platoon.world.plant import Limits, Plant, SaturationCounts
from platoon.world.sensors import SensorModel

__all__ = ["Status", "StepStatus", "World"]


class Status(StrEnum):
    """Lifecycle of a world."""

    RUNNING = "running"
    FINISHED = "finished"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class StepStatus:
    """Result of one :meth:`World.step`: the status and, on failure, why."""

    status: Status
    k: int
    message: str = ""


class World:
    """Plant and sensors of every robot of a scenario.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario. Its robots' order is the order of the state rows.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.robot_ids: tuple[str, ...] = tuple(r.id for r in scenario.robots)
        index = {rid: i for i, rid in enumerate(self.robot_ids)}
        self.index = index
        self.predecessors: tuple[int | None, ...] = tuple(
            None if r.follows is None else index[r.follows] for r in scenario.robots
        )
        initial = np.array(
            [[r.start.x, r.start.y, r.start.theta, r.start.v] for r in scenario.robots],
            dtype=np.float64,
        )
        lim = scenario.limits
        self.dt = scenario.sim.dt
        self.ticks = scenario.ticks
        self.plant = Plant(
            initial, Limits(accel=lim.accel, omega=lim.omega, speed=lim.speed), self.dt
        )
        self.sensors = SensorModel(
            self.robot_ids, self.predecessors, scenario.sensors, scenario.sim.seed
        )
        # Commands are applied in robot-id order, never in arrival order.
        self._apply_order = sorted(range(len(self.robot_ids)), key=lambda i: self.robot_ids[i])
        self.k = 0
        self.status = Status.RUNNING
        self._measured = False
        self.last_applied: tuple[list[float], list[float]] | None = None

    @property
    def state(self) -> np.ndarray:
        """True states at tick ``k``, shape (N, 4)."""
        return self.plant.state

    def saturations(self, robot: str) -> SaturationCounts:
        """Saturation counts of one robot."""
        return self.plant.saturations(self.index[robot])

    def _require_running(self, action: str) -> None:
        if self.status is not Status.RUNNING:
            raise StepContractError(
                f"cannot {action}: the world is {self.status.value} at tick {self.k}"
            )

    def measure(self) -> list[Measurement]:
        """Measurements of tick ``k``, one per robot in scenario order (call once per tick)."""
        self._require_running("measure")
        if self._measured:
            raise StepContractError(
                f"tick {self.k} was already measured; step() before measuring again"
            )
        self._measured = True
        return self.sensors.measure(self.k, self.plant._state)

    def step(self, commands: Mapping[str, Command]) -> StepStatus:
        """Apply one command per robot over one step and advance to tick ``k + 1``.

        Parameters
        ----------
        commands : mapping of str to Command
            Exactly one command per robot id, each with ``k`` equal to the current tick.

        Returns
        -------
        StepStatus
            ``running`` while ticks remain, ``finished`` after the last one, ``failed``
            (and nothing applied) if a command is missing, misaddressed or not finite.
        """
        self._require_running("step")
        if not self._measured:
            raise StepContractError(f"step() at tick {self.k} before measure()")
        n = len(self.robot_ids)
        a = [0.0] * n
        w = [0.0] * n
        for i in self._apply_order:
            rid = self.robot_ids[i]
            cmd = commands.get(rid)
            problem = None
            if cmd is None:
                problem = "no command"
            elif cmd.k != self.k or cmd.robot != rid:
                problem = f"command for robot {cmd.robot!r} tick {cmd.k}"
            elif not (math.isfinite(cmd.a) and math.isfinite(cmd.omega)):
                problem = f"non-finite command a={cmd.a}, omega={cmd.omega}"
            if problem is not None:
                self.status = Status.FAILED
                return StepStatus(Status.FAILED, self.k, f"robot {rid} at tick {self.k}: {problem}")
            a[i] = cmd.a  # type: ignore[union-attr]
            w[i] = cmd.omega  # type: ignore[union-attr]
        self.last_applied = self.plant.step(a, w)
        self.k += 1
        self._measured = False
        if self.k >= self.ticks:
            self.status = Status.FINISHED
        return StepStatus(self.status, self.k)
