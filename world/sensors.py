"""Sensor model: what each robot measures, and seeded measurement noise.

- The leader measures its absolute position and Cartesian velocity.
- A follower measures its position and velocity relative to its predecessor
  (its own minus the predecessor's).
- Every robot measures its own heading and speed (odometry).

Each measured quantity of each robot has its own random stream,
``sensor/<robot>/<quantity>``, derived from the scenario seed (see :mod:`platoon.world.rng`).
Adding a robot, or changing one robot's design, never changes another robot's noise.
Noise is drawn in blocks of :data:`NOISE_BLOCK_TICKS` ticks for speed; draws are
sequential within a stream, so the values do not depend on the block size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from platoon.protocol.messages import Measurement
from platoon.world.rng import named_stream

__all__ = ["NOISE_BLOCK_TICKS", "NoiseSource", "SensorModel"]

#: Ticks of noise drawn per refill of a stream's buffer.
NOISE_BLOCK_TICKS = 1024

#: The measured quantities, with the number of components of each.
QUANTITIES: tuple[tuple[str, int], ...] = (
    ("position", 2),
    ("velocity", 2),
    ("heading", 1),
    ("speed", 1),
)


class NoiseSpec(Protocol):
    """Duck type of a scenario noise entry (``dist`` plus its parameters)."""

    dist: str


class NoiseSource:
    """One stream of noise of fixed width, drawn in blocks.

    Parameters
    ----------
    spec : NoiseSpec
        ``dist = "none" | "uniform" (low, high) | "normal" (std, mean)``.
    width : int
        Components per tick.
    rng : numpy.random.Generator
        The stream's own generator.
    """

    def __init__(self, spec: NoiseSpec, width: int, rng: np.random.Generator) -> None:
        self._spec = spec
        self._width = width
        self._rng = rng
        self._buffer = np.zeros((0, width))
        self._next = 0
        self.active = spec.dist != "none"
        if spec.dist not in ("none", "uniform", "normal"):
            raise ValueError(f"unknown noise distribution {spec.dist!r}")

    def _refill(self) -> None:
        shape = (NOISE_BLOCK_TICKS, self._width)
        spec = self._spec
        if spec.dist == "uniform":
            self._buffer = self._rng.uniform(spec.low, spec.high, size=shape)  # type: ignore[attr-defined]
        else:
            self._buffer = self._rng.normal(spec.mean, spec.std, size=shape)  # type: ignore[attr-defined]
        self._next = 0

    def draw(self) -> list[float]:
        """Noise for one tick, as Python floats (zeros when the stream is inactive)."""
        if not self.active:
            return [0.0] * self._width
        if self._next >= self._buffer.shape[0]:
            self._refill()
        # Row by row, not the whole block at refill: converting every robot's blocks at
        # once took one realtime tick past its 10 ms deadline every NOISE_BLOCK_TICKS.
        row = self._buffer[self._next]
        self._next += 1
        return row.tolist()


@dataclass(frozen=True, slots=True)
class _RobotSensors:
    position: NoiseSource
    velocity: NoiseSource
    heading: NoiseSource
    speed: NoiseSource


class SensorModel:
    """Builds every robot's :class:`~platoon.protocol.messages.Measurement` from the true states.

    Parameters
    ----------
    robot_ids : sequence of str
        Robot ids, in the order of the state rows.
    predecessors : sequence of int or None
        For each robot, the row index of its predecessor, or None for the leader.
    sensors : object
        The scenario's ``[sensors]`` table: attributes ``position``, ``velocity``,
        ``heading``, ``speed``, each a noise spec.
    seed : int
        Scenario seed.
    """

    def __init__(
        self,
        robot_ids: Sequence[str],
        predecessors: Sequence[int | None],
        sensors: object,
        seed: int,
    ) -> None:
        if len(robot_ids) != len(predecessors):
            raise ValueError("robot_ids and predecessors differ in length")
        self._ids = tuple(robot_ids)
        self._pred = tuple(predecessors)
        self._sensors = tuple(
            _RobotSensors(
                **{
                    q: NoiseSource(
                        getattr(sensors, q), width, named_stream(seed, f"sensor/{rid}/{q}")
                    )
                    for q, width in QUANTITIES
                }
            )
            for rid in self._ids
        )

    def measure(self, k: int, state: np.ndarray) -> list[Measurement]:
        """Return every robot's noisy measurement at tick ``k``.

        Parameters
        ----------
        k : int
            Tick.
        state : ndarray, shape (N, 4)
            True states ``(x, y, θ, v)`` at tick ``k``.

        Returns
        -------
        list of Measurement
            One per robot, in row order.
        """
        rows = state.tolist()
        cart = [(r[3] * math.cos(r[2]), r[3] * math.sin(r[2])) for r in rows]
        out: list[Measurement] = []
        for i, rid in enumerate(self._ids):
            x, y, theta, v = rows[i]
            vx, vy = cart[i]
            j = self._pred[i]
            if j is not None:
                x -= rows[j][0]
                y -= rows[j][1]
                vx -= cart[j][0]
                vy -= cart[j][1]
            noise = self._sensors[i]
            npx, npy = noise.position.draw()
            nvx, nvy = noise.velocity.draw()
            (nth,) = noise.heading.draw()
            (nsp,) = noise.speed.draw()
            out.append(
                Measurement(
                    k=k,
                    robot=rid,
                    pos=(float(x + npx), float(y + npy)),
                    vel=(float(vx + nvx), float(vy + nvy)),
                    theta=float(theta + nth),
                    v=float(v + nsp),
                )
            )
        return out
