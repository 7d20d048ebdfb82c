"""Build one robot's controller from a scenario: solve its gains, make its law.

This is what an agent does at start-up. It uses only the robot's own entry of the
scenario (and the sensor model, for the noise bound): the controllers are fully
decentralised. The controller is the robot's ``controller`` (a user's class,
:mod:`platoon.agents.controller`), or the paper's law (:class:`platoon.agents.builtin.Paper`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from platoon.agents.controller import (
    ControllerBase,
    ControllerError,
    check_design,
    guarded,
    guarded_lead,
    make_controller,
)
from platoon.protocol.errors import DesignError
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import Scenario

__all__ = ["Controller", "build_controller"]


@dataclass(frozen=True)
class Controller:
    """A robot's controller together with the design that produced its gains.

    ``law`` is the controller itself; ``step(meas)`` answers a measurement (``law.step``,
    guarded for a user's controller: :func:`platoon.agents.controller.guarded`).
    ``lead`` is ``law.predecessor_command`` for a follower whose controller takes its
    predecessor's command, and ``None`` otherwise; ``follows`` is that predecessor.
    """

    robot: str
    law: ControllerBase
    design: Any  # platoon.agents.lmi.GainResult
    step: Callable[[Measurement], Command]
    lead: Callable[[Command], None] | None = None
    follows: str | None = None


def build_controller(scenario: Scenario, robot_id: str, reference: str | None = None) -> Controller:
    """Make robot ``robot_id``'s controller and run its design step.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    robot_id : str
        Which robot.
    reference : str, optional
        A controller reference that overrides the robot's (``platoon agent --controller``).

    Returns
    -------
    Controller

    Raises
    ------
    platoon.agents.controller.ControllerError
        A bad controller reference or parameters (the message names the robot).
    platoon.protocol.errors.DesignError
        If the design is infeasible or the solver fails; the message names the robot.
    """
    controller = make_controller(scenario, robot_id, reference)
    assert controller is not None  # only validate_only returns None
    robot = scenario.robot(robot_id)
    user = reference or robot.controller
    takes_lead = controller.uses_predecessor_command and not robot.is_leader
    if user is None:
        design = controller.design()
        lead = controller.predecessor_command if takes_lead else None
        return Controller(robot_id, controller, design, controller.step, lead, robot.follows)
    try:
        design = controller.design()
    except (DesignError, ControllerError):
        raise
    except Exception as exc:  # the user's design() failed: one line, exit 2
        raise ControllerError(
            f"robot {robot_id}: controller {user!r}: design() raised {exc!r}"
        ) from exc
    check_design(robot_id, user, design)
    lead = guarded_lead(controller, robot_id) if takes_lead else None
    return Controller(robot_id, controller, design, guarded(controller), lead, robot.follows)
