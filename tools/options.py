"""Command-line options shared by several commands (light: no Zenoh import at start-up)."""

from __future__ import annotations

import click

__all__ = ["DEFAULT_ENDPOINT", "connect_option"]

#: Where the world listens and agents connect when nothing else is said.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

#: The ``--connect ENDPOINT`` option of every client command (agent, record, fault).
connect_option = click.option(
    "--connect",
    "connect",
    multiple=True,
    metavar="ENDPOINT",
    help=f"The world's endpoint (repeatable) [default: {DEFAULT_ENDPOINT}].",
)
