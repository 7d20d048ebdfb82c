"""Exception classes of the platoon project.

Every error that a user can cause (a bad file, a bad flag, infeasible design
parameters) is one of these. The CLI catches :class:`PlatoonError` and prints its
message on one line; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "DesignError",
    "DesignParameterError",
    "InfeasibleDesignError",
    "PlatoonDimensionError",
    "PlatoonError",
    "ScenarioError",
    "StepContractError",
]


class PlatoonError(Exception):
    """Base class of every error the project raises on purpose."""


class ScenarioError(PlatoonError, ValueError):
    """A scenario file is missing, unreadable or invalid.

    The message names the file, the field and what is wrong, on one line.
    """


class PlatoonDimensionError(PlatoonError, ValueError):
    """A matrix or vector has the wrong shape; the message names which one."""


class DesignError(PlatoonError, ValueError):
    """An LMI design could not be carried out (bad parameters, solver failure)."""


class DesignParameterError(DesignError):
    """A design parameter is missing, out of range or not for the chosen method.

    This is bad input (exit status 2 at the CLI), not a failed design.
    """


class InfeasibleDesignError(DesignError):
    """The LMIs of a design have no solution for the given parameters.

    The message names the parameters, for example ``eta=0.001, mu1=4, mu2=0.3``.
    """


class StepContractError(PlatoonError, RuntimeError):
    """The world/agent step contract was misused (e.g. stepping a finished world)."""
