"""Launching a distributed run: the launcher, its children, the agent template."""

from __future__ import annotations

from typing import Final

from platoon.protocol.errors import PlatoonError

__all__ = ["AGENT_STARTS", "DEFAULT_AGENT_START", "LaunchError"]

#: How ``platoon run`` starts its own agents (``--agent-start``): forked from one template
#: process that imported the numerical stack once (:mod:`platoon.tools.launch.template`),
#: or each from scratch, as ``platoon agent`` typed by hand. The first is the default.
AGENT_STARTS: Final[tuple[str, ...]] = ("fork", "exec")
DEFAULT_AGENT_START: Final[str] = AGENT_STARTS[0]


class LaunchError(PlatoonError, RuntimeError):
    """A child failed; ``status`` is the exit status ``platoon run`` should return."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status
