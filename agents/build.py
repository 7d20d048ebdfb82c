"""Build one robot's controller from a scenario: solve its gains, make its law.

This is what an agent does at start-up. It uses only the robot's own entry of the
scenario (and the sensor model, for the noise bound): the controllers are fully
decentralised.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from platoon.agents.control import FollowerLaw, LeaderLaw
from platoon.agents.lmi import GainResult, design_from_spec, follower_noise_bound
from platoon.agents.offsets import make_offset
from platoon.agents.references import make_reference
from platoon.protocol.errors import DesignError
from platoon.protocol.scenario import Scenario

__all__ = ["Controller", "build_controller"]


@dataclass(frozen=True)
class Controller:
    """A robot's control law together with the design that produced its gains."""

    robot: str
    law: LeaderLaw | FollowerLaw
    design: GainResult


def build_controller(scenario: Scenario, robot_id: str) -> Controller:
    """Solve robot ``robot_id``'s LMI design and build its control law.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    robot_id : str
        Which robot.

    Returns
    -------
    Controller

    Raises
    ------
    platoon.protocol.errors.DesignError
        If the design is infeasible or the solver fails; the message names the robot.
    """
    robot = scenario.robot(robot_id)
    try:
        design = design_from_spec(robot.design, delta_e=scenario.sensors.delta_e())
    except DesignError as exc:
        raise type(exc)(f"robot {robot_id}: {exc}") from exc
    if not robot.is_leader:
        design = _with_follower_bound(design, scenario.sensors.delta_e(), robot.sigma, robot.rho)
    dt = scenario.sim.dt
    law: LeaderLaw | FollowerLaw
    if robot.is_leader:
        law = LeaderLaw(design.K, make_reference(robot.reference), dt, robot.v_min)
    else:
        law = FollowerLaw(
            design.K,
            design.P,
            sigma=robot.sigma,
            rho=robot.rho,
            offset=make_offset(robot.offset),
            dt=dt,
            v_min=robot.v_min,
            feedforward=robot.feedforward,
        )
    return Controller(robot=robot_id, law=law, design=design)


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
    return replace(design, certificate=replace(cert, noise_bound=bound, message=message))
