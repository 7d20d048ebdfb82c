"""Command-line options shared by several commands (light: no Zenoh import at start-up)."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_S",
    "DEFAULT_ENDPOINT",
    "DEFAULT_SECURE_ENDPOINT",
    "connect_option",
    "connect_timeout_option",
    "default_endpoint",
    "secure_option",
]

#: Where the world listens and agents connect when nothing else is said.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: The same with ``--secure``, which needs TLS.
DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"


def default_endpoint(secure: object) -> str:
    """The endpoint used when none is given: TLS with ``--secure``, TCP without."""
    return DEFAULT_ENDPOINT if secure is None else DEFAULT_SECURE_ENDPOINT


#: The ``--connect ENDPOINT`` option of every client command (agent, record, fault).
connect_option = click.option(
    "--connect",
    "connect",
    multiple=True,
    metavar="ENDPOINT",
    help=f"The world's endpoint (repeatable) [default: {DEFAULT_ENDPOINT}, "
    f"or {DEFAULT_SECURE_ENDPOINT} with --secure].",
)

#: Wall seconds a client keeps trying to reach the world's endpoint before it gives up.
DEFAULT_CONNECT_TIMEOUT_S = 10.0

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
