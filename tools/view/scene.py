"""What the live view shows, computed from the world's ``state`` messages and the scenario.

Pure functions and one small accumulator (:class:`Platoon`): no bus, no server. The
Foxglove messages are built in :mod:`platoon.tools.view.channels`.

Geometry (theory.md §3, §4): the leader's target is its reference ``p_r(t)``; follower
``i``'s target slot is its predecessor's position plus the offset, ``p_j + d_i(t)``. The
position error is the robot's position minus its target, the error the laws regulate
(evaluated on the true state, as :func:`platoon.tools.verdict.truth.fill_true_errors` does for
a whole run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from platoon.agents.offsets import Offset, make_offset
from platoon.agents.references import Reference, make_reference
from platoon.protocol.scenario import Scenario
from platoon.protocol.wire import StateMsg

__all__ = ["PATH_STEP_M", "Platoon", "RobotView", "reference_paths"]

#: A robot's path so far gets a new point once the robot has moved this far from the
#: last one: the path of a 60 s ramp is then some hundred points, not 6000, and the
#: scene that carries it stays small at any tick rate.
PATH_STEP_M = 0.02

#: Points of the leader's whole reference path, drawn once per scene refresh.
REFERENCE_POINTS = 400


@dataclass
class RobotView:
    """One robot's newest state, target and path so far."""

    id: str
    follows: str | None
    k: int = -1
    x: float = math.nan
    y: float = math.nan
    theta: float = math.nan
    v: float = math.nan
    target: tuple[float, float] = (math.nan, math.nan)
    path: list[tuple[float, float]] = field(default_factory=list)

    @property
    def error(self) -> tuple[float, float]:
        """Position minus target, m."""
        return (self.x - self.target[0], self.y - self.target[1])


class Platoon:
    """The platoon as the view knows it: each robot's newest state and its target.

    Parameters
    ----------
    scenario : Scenario
        The run's scenario (its references, offsets and tick).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.dt = scenario.sim.dt
        self.robots = {
            r.id: RobotView(r.id, None if r.is_leader else r.follows) for r in scenario.robots
        }
        self._refs: dict[str, Reference] = {
            r.id: make_reference(r.reference) for r in scenario.robots if r.is_leader
        }
        self._followers: dict[str, list[RobotView]] = {rid: [] for rid in self.robots}
        for r in self.robots.values():
            if r.follows is not None:
                self._followers[r.follows].append(r)
        self._offsets: dict[str, Offset] = {
            r.id: make_offset(r.offset) for r in scenario.robots if not r.is_leader
        }

    def update(self, s: StateMsg) -> list[RobotView]:
        """Take robot ``s.robot``'s state of tick ``s.k``.

        Returns the robots whose target (and so error) for tick ``s.k`` became known: this
        one if it is a leader or its predecessor's state of the tick is already here, and
        its followers whose state of the tick came first. A follower whose predecessor's
        state of the tick never comes (lost) keeps a NaN target for it.
        """
        r = self.robots[s.robot]
        r.k, r.x, r.y, r.theta, r.v = s.k, s.x, s.y, s.theta, s.v
        r.target = (math.nan, math.nan)
        if not r.path or math.dist(r.path[-1], (r.x, r.y)) >= PATH_STEP_M:
            r.path.append((r.x, r.y))
        known = []
        if self._place(r):
            known.append(r)
        for f in self._followers[r.id]:
            if f.k == s.k and not math.isfinite(f.target[0]) and self._place(f):
                known.append(f)
        return known

    def _place(self, r: RobotView) -> bool:
        """Set ``r``'s target for its tick if it can be known; True if it was."""
        t = r.k * self.dt
        if r.follows is None:
            p = self._refs[r.id].sample(t)[0]
            r.target = (float(p[0]), float(p[1]))
            return True
        lead = self.robots[r.follows]
        if lead.k != r.k:
            return False
        d = self._offsets[r.id].sample(t)[0]
        r.target = (lead.x + float(d[0]), lead.y + float(d[1]))
        return True


def reference_paths(scenario: Scenario) -> dict[str, list[tuple[float, float]]]:
    """Each leader's reference over the whole run, :data:`REFERENCE_POINTS` samples."""
    span = scenario.sim.duration
    out = {}
    for robot in scenario.robots:
        if robot.is_leader:
            ref = make_reference(robot.reference)
            samples = (
                ref.sample(span * i / REFERENCE_POINTS)[0] for i in range(REFERENCE_POINTS + 1)
            )
            out[robot.id] = [(float(p[0]), float(p[1])) for p in samples]
    return out
