"""What each robot applies: the newest effective command, held, or the loss policy.

A robot applies its newest effective command (zero-order hold). When no new command
takes effect at a tick, the world's *loss policy* decides: ``hold-brake`` holds the last
command for ``hold_s`` sim seconds (counted from the tick it took effect) and then brakes
to a stop (``a = −v/dt`` within the limit, ``ω = 0``); ``abort`` ends the run. The world
process and the in-process reference both use this class, so they agree bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec

from platoon.protocol.constants import POLICIES
from platoon.protocol.errors import PlatoonError
from platoon.protocol.messages import Command
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, FALLBACK_NONE

__all__ = ["Actuator", "Applied", "PolicyAbort"]


class PolicyAbort(PlatoonError, RuntimeError):
    """The ``abort`` policy ended the run: a robot had no new command."""


@dataclass(frozen=True, slots=True)
class Applied:
    """The command a robot applies over one step, and where it came from.

    Attributes
    ----------
    cmd : Command
        Stamped with the current tick, as :meth:`platoon.world.world.World.step` requires.
    mode : int
        ``FALLBACK_NONE`` (a new command), ``FALLBACK_HOLD`` or ``FALLBACK_BRAKE``.
    age : int
        Ticks between the measurement behind the command and now; −1 when braking.
    tainted : bool
        The command derives from a payload the channel biased.
    transition : str or None
        ``"hold"``, ``"brake"`` or ``"resumed"`` when the mode changed at this tick.
    """

    cmd: Command
    mode: int
    age: int
    tainted: bool
    transition: str | None


class Actuator:
    """Zero-order hold and loss policy of every robot.

    Parameters
    ----------
    policy : {"hold-brake", "abort"}
    hold_ticks : int
        Ticks to hold the last command before braking.
    accel_limit : float
        Braking is ``a = −v/dt`` clipped to ``±accel_limit``.
    dt : float
        Tick length, s.
    """

    def __init__(self, policy: str, hold_ticks: int, accel_limit: float, dt: float) -> None:
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        self.policy = policy
        self.hold_ticks = hold_ticks
        self.accel_limit = accel_limit
        self.dt = dt
        self._last: dict[str, tuple[int, int, Command, bool]] = {}
        self._mode: dict[str, int] = {}

    def apply(
        self, k: int, robot: str, new: Command | None, msg_k: int, tainted: bool, v: float
    ) -> Applied:
        """The command ``robot`` applies over step ``k``.

        Parameters
        ----------
        k : int
            Current tick.
        robot : str
        new : Command or None
            The command that takes effect at ``k``, if one does.
        msg_k : int
            Tick of the measurement ``new`` answers (ignored without ``new``).
        tainted : bool
            ``new`` derives from a biased payload.
        v : float
            The robot's speed, for braking.

        Raises
        ------
        PolicyAbort
            No new command and the policy is ``abort``.
        """
        if new is not None:
            self._last[robot] = (k, msg_k, new, tainted)
            mode, age = FALLBACK_NONE, k - msg_k
            cmd = new if new.k == k else msgspec.structs.replace(new, k=k)
        elif self.policy == "abort":
            raise PolicyAbort(f"robot {robot} has no command for tick {k} and the policy is abort")
        else:
            last = self._last.get(robot)
            if last is not None and k - last[0] <= self.hold_ticks:
                mode, age, tainted = FALLBACK_HOLD, k - last[1], last[3]
                cmd = msgspec.structs.replace(last[2], k=k)
            else:
                mode, age, tainted = FALLBACK_BRAKE, -1, False
                a = min(max(-v / self.dt, -self.accel_limit), self.accel_limit)
                cmd = Command(k=k, robot=robot, a=a, omega=0.0, u=(0.0, 0.0), u_fb=(0.0, 0.0))
        before = self._mode.get(robot, FALLBACK_NONE)
        transition = None
        if mode != before:
            self._mode[robot] = mode
            transition = {FALLBACK_NONE: "resumed", FALLBACK_HOLD: "hold"}.get(mode, "brake")
        return Applied(cmd, mode, age, tainted, transition)
