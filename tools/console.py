"""What the CLI prints: rich consoles for its tables, and strict JSON; its logging, and
the stack dump every platoon process gives on request."""

from __future__ import annotations

import faulthandler
import logging
import math
import os
import signal
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rich.console import Console

__all__ = [
    "STACK_DUMP_SIGNAL",
    "enable_stack_dumps",
    "fmt_value",
    "json_safe",
    "setup_logging",
    "wide_console",
]

#: ``kill -USR1 PID`` makes a platoon process print every thread's Python stack to its
#: stderr (its log under ``platoon run``) and go on: a hung process explains itself
#: without a debugger (docs/cli.md, "Diagnosing a hung process"). None where the platform
#: has no such signal.
STACK_DUMP_SIGNAL: signal.Signals | None = getattr(signal, "SIGUSR1", None)

#: Width of tables written to a pipe or file (a terminal uses its own width).
PIPE_WIDTH = 140


def wide_console() -> Console:
    """A stdout console; wide when stdout is not a terminal, so logs keep whole tables."""
    from rich.console import Console  # here: every process imports this module at start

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


def enable_stack_dumps() -> None:
    """Dump every thread's stack to stderr on :data:`STACK_DUMP_SIGNAL` (``faulthandler``).

    The handler runs in C, so it answers even while the main thread waits inside Zenoh
    or a solver, where no Python signal handler can run. A forked process inherits it,
    and writes to its own stderr (file descriptor 2).
    """
    if STACK_DUMP_SIGNAL is not None:
        faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True)


def enable_zenoh_log() -> None:
    """Let ``RUST_LOG`` turn on Zenoh's own log (the bus processes: world, agent, record,
    and the agent template, whose forked agents inherit it).

    Zenoh logs nothing unless a process asks it to, and its debug log is the only place
    where it says that it dropped a message (docs/protocol.md, "Topology"). zenoh-python
    writes that log to stdout, so a verb whose stdout is its result (``--json``) must not
    call this. Without ``RUST_LOG`` it does nothing and does not import Zenoh.
    """
    if os.environ.get("RUST_LOG"):
        import zenoh

        zenoh.try_init_log_from_env()


def setup_logging(verbose: bool) -> None:
    """INFO to stderr with ``-v``, WARNING otherwise (every command, and a forked agent)."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(name)s: %(levelname)s: %(message)s",
        stream=sys.stderr,
    )
