"""The built-in controllers, through the same interface as a user's (docs/controllers.md).

:class:`Paper` is the paper's design and laws (theory.md §3–§4): the robot's LMI design
(``[robot.design]``), then law (9) for the leader or law (22) with the boundary layer for a
follower. It is what a robot without ``controller`` runs.

:class:`StringStable` is the same design and law (22) with the predecessor's command fed
forward (theory-notes §14): the link's error no longer sees the predecessor's
acceleration, only what its command did not announce, so errors do not grow along a chain.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

from platoon.agents.control import FollowerLaw, LeaderLaw
from platoon.agents.controller import ControllerBase
from platoon.agents.lmi import GainResult, design_from_spec, follower_noise_bound
from platoon.agents.offsets import make_offset
from platoon.agents.references import make_reference
from platoon.protocol.constants import LAW_PAPER, LAW_STRING_STABLE
from platoon.protocol.errors import DesignError
from platoon.protocol.messages import Command, Measurement

__all__ = ["Paper", "StringStable"]


class Paper(ControllerBase):
    """The paper's LMI design and its leader or follower law, by the robot's role."""

    law: LeaderLaw | FollowerLaw
    #: Feed the predecessor's command forward (:class:`StringStable`).
    lead_feedforward: ClassVar[bool] = False
    stateless = True
    declared_law = LAW_PAPER

    def design(self) -> GainResult:
        """Solve ``[robot.design]`` and build the law with its ``K`` (and ``P``)."""
        ctx = self.context
        robot = ctx.robot
        if robot.design is None:  # the schema requires it when no controller is named
            raise DesignError(f"robot {robot.id}: the paper's law needs a [robot.design] table")
        try:
            design = design_from_spec(robot.design, delta_e=ctx.delta_e)
        except DesignError as exc:
            raise type(exc)(f"robot {robot.id}: {exc}") from exc
        if robot.is_leader:
            self.law = LeaderLaw(design.K, make_reference(robot.reference), ctx.dt, robot.v_min)
            self._bind()
            return design
        design = _with_follower_bound(design, ctx.delta_e, robot.sigma, robot.rho)
        if self.lead_feedforward:
            design = _with_disturbance(design, "unannounced")
        self.law = FollowerLaw(
            design.K,
            design.P,
            sigma=robot.sigma,
            rho=robot.rho,
            offset=make_offset(robot.offset),
            dt=ctx.dt,
            v_min=robot.v_min,
            feedforward=robot.feedforward,
            lead_feedforward=self.lead_feedforward,
        )
        self._bind()
        return design

    def _bind(self) -> None:
        # The law's own step replaces the delegating method on this instance: it is called
        # once per robot and tick, and the hop cost about 0.35 µs of a 2.6 µs step.
        self.step = self.law.step  # type: ignore[method-assign]

    def step(self, meas: Measurement) -> Command:
        """Law (9) or (22) on ``meas`` (replaced by the law's own ``step`` once designed)."""
        return self.law.step(meas)


class StringStable(Paper):
    """The paper's design with law (22) plus the predecessor's command (theory-notes §14).

    A follower adds ``u^{i−1}``, its predecessor's Cartesian command of the same tick, to
    law (22). Its error then obeys ``ė = (A+BK)e + BKδ − B(s^{i−1} − u^{i−1})`` plus the
    robust term: the same LMI certifies it, with Assumption 2 on the unannounced part
    ``s^{i−1} − u^{i−1}`` (zero while the predecessor's command is applied exactly, fresh
    and unsaturated), so ``σ`` can be small. The leader runs law (9) as in :class:`Paper`.
    """

    lead_feedforward = True
    uses_predecessor_command = True
    stateless = False  # the law holds the predecessor's last command
    declared_law = LAW_STRING_STABLE

    def predecessor_command(self, cmd: Command) -> None:
        """Feed ``cmd.u`` forward in the next step (and name ``cmd.k`` in its command)."""
        law = self.law  # only followers are handed one
        law.lead = cmd.u  # type: ignore[union-attr]
        law.lead_k = cmd.k  # type: ignore[union-attr]


def _with_disturbance(design: GainResult, disturbance: str) -> GainResult:
    """The design with its certificate's Assumption 2 on ``disturbance``."""
    cert = design.certificate
    message = f"{cert.message}; Assumption 2 on the predecessor's unannounced acceleration"
    result: Any = replace(
        design, certificate=replace(cert, disturbance=disturbance, message=message)
    )
    return result


def _with_follower_bound(
    design: GainResult, delta_e: float, sigma: float, rho: float
) -> GainResult:
    """Replace the linear-loop noise bound by the follower's (robust term included).

    The design's bound covers ``ė = (A+BK)e + BKδ`` only; a follower's law (22) adds the
    robust term, whose effect :func:`platoon.agents.lmi.follower_noise_bound` accounts for.
    """
    cert = design.certificate
    if cert.noise_bound is None or sigma == 0.0:
        return design
    bound = follower_noise_bound(design.P, cert.alpha, cert.b, delta_e, sigma, rho)
    message = f"{cert.message}; follower bound with sigma={sigma:g}, rho={rho:g}: {bound:.4g}"
    result: Any = replace(design, certificate=replace(cert, noise_bound=bound, message=message))
    return result
