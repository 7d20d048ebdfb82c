"""The world process's failures (their exit statuses: docs/cli.md)."""

from __future__ import annotations

from platoon.protocol.errors import PlatoonError

__all__ = ["StartupTimeout", "WorldFailure"]


class WorldFailure(PlatoonError, RuntimeError):
    """The world could not start or complete its run; the message says why."""


class StartupTimeout(WorldFailure):
    """Not every agent came up in time; the message names the missing ones."""
