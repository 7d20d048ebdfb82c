"""Command-line options shared by several commands (light: no Zenoh import at start-up).

One convention on every verb: ``-o/--out`` is where the result goes, ``--json`` prints the
result as one JSON object, ``-q`` prints only the final line, ``-v`` logs to stderr.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from platoon.protocol.constants import (
    CLOCKS,
    DEFAULT_DEADLINE_S,
    DEFAULT_FETCH_TIMEOUT_S,
    DEFAULT_HOLD_S,
    DEFAULT_POLICY,
    DEFAULT_STARTUP_TIMEOUT_S,
    POLICIES,
)
from platoon.protocol.scenario import scenario_with_overrides
from platoon.tools.bus.endpoints import (
    DEFAULT_CONNECT_TIMEOUT_S,
    DEFAULT_ENDPOINT,
    DEFAULT_SECURE_ENDPOINT,
)
from platoon.tools.console import enable_zenoh_log, json_safe, setup_logging

__all__ = [
    "connect_option",
    "connect_timeout_option",
    "emit",
    "enable_zenoh_log",
    "fetch_timeout_option",
    "json_option",
    "out_option",
    "override_options",
    "quiet_option",
    "runtime_options",
    "scenario_with_overrides",
    "secure_option",
    "setup_logging",
    "verbose_option",
    "view_address",
    "view_options",
]

#: The ``--connect ENDPOINT`` option of every client command (agent, record, fault).
connect_option = click.option(
    "--connect",
    "connect",
    multiple=True,
    metavar="ENDPOINT",
    help=f"The world's endpoint (repeatable) [default: {DEFAULT_ENDPOINT}, "
    f"or {DEFAULT_SECURE_ENDPOINT} with --secure].",
)

#: ``--connect-timeout`` of the agent and the recorder, which may start before the world
#: listens (``platoon run`` starts them together, so that their imports overlap).
connect_timeout_option = click.option(
    "--connect-timeout",
    "connect_timeout_s",
    type=click.FloatRange(min=0.0, min_open=True),
    default=DEFAULT_CONNECT_TIMEOUT_S,
    show_default=True,
    help="Wall seconds to keep trying to reach --connect before giving up.",
)

#: ``--secure DIR`` of every bus command: mutual TLS, user/password and access control.
secure_option = click.option(
    "--secure",
    "secure",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    metavar="DIR",
    help="Mutual TLS, user/password and access control with the credentials in DIR "
    "(made by `platoon certs`; see docs/security.md). Endpoints must be tls/HOST:PORT.",
)


# --------------------------------------------------------------------------- shared flags


#: ``-o/--out``: where a command writes its result (a directory or a file, per command).
def out_option(help_text: str, *, file: bool = False, required: bool = False) -> Any:
    """The ``-o/--out PATH`` option: the same name and meaning on every verb."""
    return click.option(
        "-o",
        "--out",
        "out",
        required=required,
        default=None,
        type=click.Path(dir_okay=not file, file_okay=file, path_type=Path),
        help=help_text,
    )


#: ``--json``: print the result as one JSON object instead of tables.
json_option = click.option(
    "--json", "as_json", is_flag=True, help="Print the result as one JSON object."
)

#: ``-q/--quiet``: print only the final line (and errors).
quiet_option = click.option("--quiet", "-q", is_flag=True, help="Print only the final line.")

#: ``-v/--verbose``: log to stderr.
verbose_option = click.option(
    "--verbose", "-v", is_flag=True, help="Log to stderr (the world: every event)."
)


#: ``--allow-failed-checks`` and ``--allow-not-verified``: which verdicts exit 0
#: (:func:`platoon.tools.exits.verdict_exit`).
def verdict_options(f: Any) -> Any:
    """Add the two flags that let a script accept a verdict other than PASSED."""
    f = click.option(
        "--allow-not-verified",
        is_flag=True,
        help="Exit 0 when the verdict is NOT VERIFIED (FAILED still exits 1).",
    )(f)
    return click.option(
        "--allow-failed-checks",
        is_flag=True,
        help="Exit 0 whatever the verdict (FAILED or NOT VERIFIED).",
    )(f)


#: ``--fetch-timeout`` of the clients that may fetch the scenario from the world.
fetch_timeout_option = click.option(
    "--fetch-timeout",
    "fetch_timeout_s",
    type=click.FloatRange(min=0.0, min_open=True),
    default=DEFAULT_FETCH_TIMEOUT_S,
    show_default=True,
    help="Wall seconds to wait for the world's scenario.",
)


def emit(result: Any, line: str, *, as_json: bool) -> None:
    """Print a verb's result: one JSON object with ``--json``, else ``line``.

    ``result`` is JSON data; a non-finite float in it becomes null, so the output is
    strict JSON.
    """
    if as_json:
        click.echo(json.dumps(json_safe(result), allow_nan=False))
    else:
        click.echo(line)


def override_options(f: Any) -> Any:
    """``--seed`` and ``--noise-free``: overrides applied to the scenario on loading."""
    f = click.option(
        "--noise-free",
        is_flag=True,
        help="Turn every sensor's noise off (the bounds are then noise-free).",
    )(f)
    return click.option(
        "--seed", type=click.IntRange(min=0), default=None, help="Override the scenario's seed."
    )(f)


def runtime_options(f: Any) -> Any:
    """Options shared by ``run`` (distributed) and ``world``: clock, deadline, policy."""
    f = click.option(
        "--hold",
        "hold_s",
        type=click.FloatRange(min=0.0),
        default=DEFAULT_HOLD_S,
        show_default=True,
        help="Sim seconds a robot without commands holds its last one before braking.",
    )(f)
    f = click.option(
        "--policy",
        type=click.Choice(POLICIES),
        default=DEFAULT_POLICY,
        show_default=True,
        help="What a robot gets when its agent is lost or late.",
    )(f)
    f = click.option(
        "--startup-timeout",
        "startup_timeout_s",
        type=click.FloatRange(min=0.0, min_open=True),
        default=DEFAULT_STARTUP_TIMEOUT_S,
        show_default=True,
        help="Wall seconds to wait for every agent.",
    )(f)
    f = click.option(
        "--deadline",
        "deadline_s",
        type=click.FloatRange(min=0.0, min_open=True),
        default=DEFAULT_DEADLINE_S,
        show_default=True,
        help="Lockstep: wall seconds to wait for a tick's commands.",
    )(f)
    return click.option(
        "--clock",
        type=click.Choice(CLOCKS),
        default=CLOCKS[0],
        show_default=True,
        help="Lockstep or realtime.",
    )(f)


def view_options(what: str) -> Any:
    """``--view``, ``--view-host`` and ``--view-port`` of a command that can start a live
    Foxglove view of ``what`` (docs/view.md)."""
    from platoon.tools.view import DEFAULT_VIEW_HOST, DEFAULT_VIEW_PORT

    def decorate(f: Any) -> Any:
        f = click.option(
            "--view-port",
            type=click.IntRange(0, 65535),
            default=DEFAULT_VIEW_PORT,
            show_default=True,
            help="With --view: its port (0: any free port).",
        )(f)
        f = click.option(
            "--view-host",
            default=DEFAULT_VIEW_HOST,
            show_default=True,
            help="With --view: the address it listens on (0.0.0.0: every interface).",
        )(f)
        return click.option(
            "--view",
            "view",
            is_flag=True,
            help=f"Serve {what} live to the Foxglove app (docs/view.md).",
        )(f)

    return decorate


def view_address(view: bool, host: str, port: int, **flags: bool) -> tuple[str, int] | None:
    """``(host, port)`` with ``--view``, else None; a view option without it is an error.

    ``flags`` are further view-only flags (``view_wait=...``), refused without ``--view``.
    """
    ctx = click.get_current_context()
    if not view:
        given = [
            name
            for name in ("view_host", "view_port", *flags)
            if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT
        ]
        if given:
            option = "--" + given[0].replace("_", "-")
            raise click.UsageError(f"{option} needs --view")
        return None
    return host, port
