"""A controller that is not the paper's: PD on the formation error, plus feed-forward.

Run it with a scenario whose robots name it (``docs/examples/pd-case2.toml``)::

    platoon run docs/examples/pd-case2.toml --in-process

It claims no guarantee (:func:`~platoon.agents.controller.uncertified`), so the verdict for
its robots is NOT VERIFIED, never PASSED (docs/verdicts.md).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from platoon.agents.control import cartesian_to_unicycle
from platoon.agents.controller import ControllerBase, uncertified
from platoon.agents.offsets import make_offset
from platoon.agents.references import make_reference
from platoon.protocol.messages import Command, Measurement


class PDParams(BaseModel):
    """``[robot.params]`` of :class:`PD`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp: float = Field(gt=0.0, description="position gain, 1/s²")
    kv: float = Field(gt=0.0, description="velocity gain, 1/s")


class PD(ControllerBase):
    """``u = −kp·e_p − kv·e_v + feed-forward``.

    The leader tracks its reference with ``a_r`` fed forward; a follower regulates the
    offset to its predecessor with ``d̈`` fed forward and the offset's rate ``ḋ`` removed
    from the velocity error. Both use the robot's own heading and speed for the (a, ω) map.
    """

    Params = PDParams

    def design(self) -> object:
        """No LMI: publish the gain ``[[-kp, 0, -kv, 0], [0, -kp, 0, -kv]]`` uncertified."""
        robot = self.context.robot
        self._ref = make_reference(robot.reference) if robot.is_leader else None
        self._off = None if robot.is_leader else make_offset(robot.offset)
        kp, kv = self.params.kp, self.params.kv  # type: ignore[attr-defined]
        K = [[-kp, 0.0, -kv, 0.0], [0.0, -kp, 0.0, -kv]]
        return uncertified("pd", K=K, message="PD with feed-forward: no certificate claimed")

    def step(self, meas: Measurement) -> Command:
        """The PD command for ``meas``."""
        t = meas.k * self.context.dt
        sample = self._ref.sample(t) if self._ref is not None else self._off.sample(t)  # type: ignore[union-attr]
        (px, py), (vx, vy), (ax, ay) = sample
        kp, kv = self.params.kp, self.params.kv  # type: ignore[attr-defined]
        f1 = -kp * (meas.pos[0] - px) - kv * (meas.vel[0] - vx)
        f2 = -kp * (meas.pos[1] - py) - kv * (meas.vel[1] - vy)
        u1, u2 = f1 + ax, f2 + ay
        a, w = cartesian_to_unicycle(u1, u2, meas.theta, meas.v, self.context.robot.v_min)
        assert math.isfinite(a) and math.isfinite(w)
        return Command(k=meas.k, robot=meas.robot, a=a, omega=w, u=(u1, u2), u_fb=(f1, f2))
