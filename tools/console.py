"""What the CLI prints: rich consoles for its tables, and strict JSON."""

from __future__ import annotations

import logging
import math
import sys
from typing import Any

from rich.console import Console

__all__ = ["fmt_value", "json_safe", "setup_logging", "wide_console"]

#: Width of tables written to a pipe or file (a terminal uses its own width).
PIPE_WIDTH = 140


def wide_console() -> Console:
    """A stdout console; wide when stdout is not a terminal, so logs keep whole tables."""
    return Console(width=None if sys.stdout.isatty() else PIPE_WIDTH)


def json_safe(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None, so the JSON is strict."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def fmt_value(x: Any) -> str:
    """A value for a table cell: 4 significant digits, ``—`` for none, yes/no for a bool."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return "NaN" if math.isnan(x) else f"{x:.4g}"
    return str(x)


def setup_logging(verbose: bool) -> None:
    """INFO to stderr with ``-v``, WARNING otherwise (every command, and a forked agent)."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(name)s: %(levelname)s: %(message)s",
        stream=sys.stderr,
    )
