"""Rich consoles for the CLI's tables."""

from __future__ import annotations

import sys

from rich.console import Console

__all__ = ["wide_console"]

#: Width of tables written to a pipe or file (a terminal uses its own width).
PIPE_WIDTH = 140


def wide_console() -> Console:
    """A stdout console; wide when stdout is not a terminal, so logs keep whole tables."""
    return Console(width=None if sys.stdout.isatty() else PIPE_WIDTH)
