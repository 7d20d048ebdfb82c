"""The records exchanged between the world and the agents: a measurement and a command.

In-process they are passed as they are; on the bus they are the bodies of the ``meas`` and
``cmd`` messages (:mod:`platoon.protocol.wire`), whose fields and rules are these
declarations. Time is the integer tick ``k``; sim time is ``k * dt``.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from platoon.protocol.fields import Wire

__all__ = ["ROBOT_ID_CHARS", "Command", "Measurement", "Robot", "Vec2"]

#: Longest robot id on the wire, in characters.
ROBOT_ID_CHARS = 64

#: A pair of doubles.
Vec2 = tuple[float, float]

#: The robot a message is about; it must be the robot of the key it travels on.
Robot = Annotated[
    str,
    Wire("str", doc="the robot; must equal the key's robot", limit=ROBOT_ID_CHARS, key_robot=True),
]


class Measurement(msgspec.Struct, frozen=True, gc=False):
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
    lead_k : int
        Not a sensor reading: the tick of the newest measurement the world has handed this
        robot's predecessor and expects it to answer, or −1 (a leader, or none yet). A
        follower that feeds its predecessor's command forward waits for the command
        answering it (docs/controllers.md). Set at delivery.
    """

    k: int
    robot: Robot
    pos: Annotated[
        Vec2,
        Wire(
            "vec",
            "m",
            "leader: its absolute position `(x, y)`; follower: its position relative to its "
            "predecessor, `(x^i − x^{i−1}, y^i − y^{i−1})`",
            parts=("x", "y"),
        ),
    ]
    vel: Annotated[
        Vec2,
        Wire(
            "vec",
            "m/s",
            "leader: its absolute velocity `(v cos θ, v sin θ)`; follower: relative to its "
            "predecessor",
            parts=("x", "y"),
        ),
    ]
    theta: Annotated[float, Wire("number", "rad", "the robot's own heading (odometry)")]
    v: Annotated[float, Wire("number", "m/s", "the robot's own speed (odometry)")]
    lead_k: Annotated[
        int,
        Wire(
            "int",
            "tick",
            "the tick of the newest measurement the world has handed this robot's "
            "predecessor and expects it to answer; `−1`: none yet (or a leader). A follower "
            "that feeds its predecessor's command forward waits for the command answering it",
            minimum=-1,
            optional=True,
        ),
    ] = -1


class Command(msgspec.Struct, frozen=True, gc=False):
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
    lead_k : int
        The tick of the predecessor's command the law fed forward (the string-stable law,
        docs/controllers.md), or −1 when it fed none forward. With ``k``, it says what the
        command was computed from, so that the verdict can compute it again
        (docs/verdicts.md, "Law conformance").
    """

    k: int
    robot: Robot
    a: Annotated[float, Wire("number", "m/s²", "requested acceleration")]
    omega: Annotated[float, Wire("number", "rad/s", "requested turn rate")]
    u: Annotated[
        Vec2,
        Wire(
            "vec",
            "m/s²",
            "the Cartesian acceleration the law asked for (eq. (9)/(22))",
            parts=("x", "y"),
        ),
    ]
    u_fb: Annotated[
        Vec2,
        Wire(
            "vec",
            "m/s²",
            "its feedback part `K ẽ`, reported for the `‖K e‖ < η` check",
            parts=("x", "y"),
        ),
    ]
    lead_k: Annotated[
        int,
        Wire(
            "int",
            "tick",
            "the tick of the predecessor's command the law fed forward (the string-stable "
            "law); `−1`: none. With `k` it names what the command was computed from",
            minimum=-1,
            optional=True,
        ),
    ] = -1
