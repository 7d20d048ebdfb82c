"""Message types exchanged between the world and the agents.

In this first version they are passed in-process; the distributed runtime encodes
the same records with msgpack. Time is the integer tick ``k``; sim time is ``k * dt``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Command", "Measurement"]


@dataclass(frozen=True, slots=True)
class Measurement:
    """What one robot's sensors report at tick ``k`` (noise already added).

    Attributes
    ----------
    k : int
        Tick of the measurement.
    robot : str
        Id of the measuring robot.
    pos : tuple of float
        For the leader, its absolute position ``(x, y)``. For a follower, its
        position relative to its predecessor, ``(x^i - x^{i-1}, y^i - y^{i-1})``.
    vel : tuple of float
        For the leader, its absolute Cartesian velocity ``(v cos θ, v sin θ)``.
        For a follower, its velocity relative to its predecessor.
    theta : float
        The robot's own heading (odometry), rad.
    v : float
        The robot's own speed (odometry), m/s.
    """

    k: int
    robot: str
    pos: tuple[float, float]
    vel: tuple[float, float]
    theta: float
    v: float


@dataclass(frozen=True, slots=True)
class Command:
    """One agent's reply to the measurement of tick ``k``.

    Attributes
    ----------
    k : int
        Tick of the measurement this command answers.
    robot : str
        Id of the commanded robot.
    a, omega : float
        Requested acceleration (m/s^2) and turn rate (rad/s). The world saturates
        them to its limits; the agent does not.
    u : tuple of float
        The Cartesian acceleration the law asked for, ``u`` of eq. (9)/(22).
    u_fb : tuple of float
        Its feedback part ``K ẽ`` (the paper's "a"), reported for the ``‖K e‖ < η`` check.
    """

    k: int
    robot: str
    a: float
    omega: float
    u: tuple[float, float]
    u_fb: tuple[float, float]
