"""Exit statuses, and the one table from exception to status.

Every error a user can cause ends as one line on stderr and a documented exit status
(docs/cli.md), never a traceback:

====  ==========================================================
0     success; the verdict is PASSED (``run``, ``check``)
1     the verdict is FAILED (``run``, ``check``), a gain did not certify
      (``design --verify-gain``), a regression or rerun found a difference, ``recover``
      lost something (its output is written all the same)
2     bad input: a bad scenario file, flag or value
3     an LMI design is infeasible or its solver failed
4     the run itself failed (a step-contract violation, the abort policy, a failed child)
5     start-up timed out (the message names the missing agents), or no world answered
6     the bus could not be opened (port in use, endpoint unreachable)
7     an agent lost its world before the end of the run
8     the verdict is NOT VERIFIED (``run``, ``check``): a claimed guarantee could not be
      evaluated, or a robot claims none
130   interrupted (Ctrl-C or SIGTERM); every child process has been stopped
====  ==========================================================

Commands raise; :func:`exit_on_error` at the edge of each command turns what they raise
into the line and the status. :func:`exit_status` is the table.
"""

from __future__ import annotations

import contextlib
import functools
import re
import sys
from collections.abc import Callable, Iterator
from typing import Final, NoReturn

import click

from platoon.protocol.errors import (
    DesignError,
    DesignParameterError,
    PlatoonError,
    StepContractError,
)
from platoon.tools.verdict.status import NOT_VERIFIED, VERDICT_PASSED

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_BUS",
    "EXIT_CHECKS_FAILED",
    "EXIT_DESIGN",
    "EXIT_INTERRUPTED",
    "EXIT_NOT_VERIFIED",
    "EXIT_OK",
    "EXIT_RUNTIME",
    "EXIT_TIMEOUT",
    "EXIT_WORLD_LOST",
    "exit_on_error",
    "exit_status",
    "fail",
    "verdict_exit",
    "zenoh_message",
]

EXIT_OK: Final[int] = 0
EXIT_CHECKS_FAILED: Final[int] = 1
EXIT_BAD_INPUT: Final[int] = 2
EXIT_DESIGN: Final[int] = 3
EXIT_RUNTIME: Final[int] = 4
EXIT_TIMEOUT: Final[int] = 5
EXIT_BUS: Final[int] = 6
EXIT_WORLD_LOST: Final[int] = 7
EXIT_NOT_VERIFIED: Final[int] = 8
EXIT_INTERRUPTED: Final[int] = 130


def verdict_exit(verdict: str, *, allow_failed: bool, allow_not_verified: bool) -> int:
    """The exit status of a verdict: 0, :data:`EXIT_CHECKS_FAILED` or :data:`EXIT_NOT_VERIFIED`.

    ``allow_failed`` (``--allow-failed-checks``) accepts every verdict;
    ``allow_not_verified`` (``--allow-not-verified``) accepts NOT VERIFIED only.
    """
    if verdict == VERDICT_PASSED or allow_failed:
        return EXIT_OK
    if verdict == NOT_VERIFIED:
        return EXIT_OK if allow_not_verified else EXIT_NOT_VERIFIED
    return EXIT_CHECKS_FAILED


#: A row of the table: the exception class and its status (or a function of the exception).
_Row = tuple[type[BaseException], int | Callable[[BaseException], int]]


@functools.cache
def _table() -> tuple[_Row, ...]:
    """The exception classes and their statuses, most specific first.

    Built on first use: the classes live in modules (the world process, the agent, the
    launcher, Zenoh) that a command which never raises them should not pay to import.
    """
    import zenoh

    from platoon.agents.controller import ControllerStepError
    from platoon.agents.process import WorldLost
    from platoon.protocol.discovery import NoWorld
    from platoon.tools.launch import LaunchError
    from platoon.world.actuator import PolicyAbort
    from platoon.world.errors import StartupTimeout, WorldFailure

    def launch_status(exc: BaseException) -> int:
        status = getattr(exc, "status", 0)
        return status if status > 0 else EXIT_RUNTIME

    return (
        (LaunchError, launch_status),
        (DesignParameterError, EXIT_BAD_INPUT),
        (DesignError, EXIT_DESIGN),
        (StartupTimeout, EXIT_TIMEOUT),
        (NoWorld, EXIT_TIMEOUT),
        (WorldLost, EXIT_WORLD_LOST),
        (StepContractError, EXIT_RUNTIME),
        (ControllerStepError, EXIT_RUNTIME),
        (WorldFailure, EXIT_RUNTIME),
        (PolicyAbort, EXIT_RUNTIME),
        (zenoh.ZError, EXIT_BUS),
        (click.UsageError, EXIT_BAD_INPUT),
        (KeyboardInterrupt, EXIT_INTERRUPTED),
        (OSError, EXIT_RUNTIME),
    )


def exit_status(exc: BaseException) -> int:
    """The documented exit status of ``exc``; any other platoon error is bad input."""
    for cls, status in _table():
        if isinstance(exc, cls):
            return status if isinstance(status, int) else status(exc)
    return EXIT_BAD_INPUT


def zenoh_message(exc: BaseException) -> str:
    """Zenoh's error text without its Rust source location."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return re.sub(r" at /\S+\.rs:\d+\.?", "", text).strip()


def _message(exc: BaseException, path: object = None) -> str:
    """The one line that describes ``exc`` (``path``: the file an OS error is about)."""
    import zenoh

    if isinstance(exc, zenoh.ZError):
        return f"bus: {zenoh_message(exc)}"
    if isinstance(exc, click.UsageError):
        return exc.format_message()
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted"
    if isinstance(exc, OSError) and exc.strerror:
        name = exc.filename or path
        where = f"{name}: " if name else ""
        return f"{where}{exc.strerror}"
    return str(exc) or type(exc).__name__


def fail(message: str, status: int) -> NoReturn:
    """Print ``platoon: error: MESSAGE`` on stderr and exit with ``status``."""
    click.echo(f"platoon: error: {message}", err=True)
    sys.exit(status)


@contextlib.contextmanager
def exit_on_error(
    prefix: str = "",
    *,
    os_status: int = EXIT_RUNTIME,
    interrupted: str = "interrupted",
    path: object = None,
) -> Iterator[None]:
    """Turn what a command raises into one line on stderr and its exit status.

    Parameters
    ----------
    prefix : str
        Put before the message (``"replay: "``, ``"agent f1: "``).
    os_status : int
        The status of a plain ``OSError`` (a file a user named, e.g. ``certs DIR``, is bad
        input; a full disk during a run is a runtime failure).
    interrupted : str
        The message for Ctrl-C (SIGTERM is turned into Ctrl-C by the launcher).
    path : path, optional
        The file or directory the command writes: named in an OS error that names none
        (a full disk raises from inside a library with no file name).

    Anything else (a bug) propagates with its traceback.
    """
    try:
        yield
    except BaseException as exc:
        if not _is_user_error(exc):
            raise
        if isinstance(exc, KeyboardInterrupt):
            fail(f"{prefix}{interrupted}", EXIT_INTERRUPTED)
        status = os_status if _is_plain_os_error(exc) else exit_status(exc)
        fail(f"{prefix}{_message(exc, path)}", status)


def _is_user_error(exc: BaseException) -> bool:
    """An error the table knows: ours, a usage error, Ctrl-C, the OS's or the bus's."""
    import zenoh

    known = (PlatoonError, click.UsageError, KeyboardInterrupt, OSError, zenoh.ZError)
    return isinstance(exc, known)


def _is_plain_os_error(exc: BaseException) -> bool:
    """An ``OSError`` that is not also a platoon error (those have their own status)."""
    return isinstance(exc, OSError) and not isinstance(exc, PlatoonError)
