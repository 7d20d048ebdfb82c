"""The ``platoon`` command line: one group whose verbs live in :mod:`platoon.tools.commands`.

Each verb is a module of :mod:`platoon.tools.commands` with a ``command``; the group imports
it only when that verb runs, so ``platoon agent`` and ``platoon world``, which start once per
robot and per run, do not pay for the imports of ``export``, ``replay`` or ``bench``
(docs/performance.md). Exit statuses and the one table from exception to status are in
:mod:`platoon.tools.exits`; no module imports this one.

Shell completion is click's: ``eval "$(_PLATOON_COMPLETE=bash_source platoon)"`` (or
``zsh_source``, ``fish_source``), as docs/cli.md shows.
"""

from __future__ import annotations

import importlib

import click

from platoon.protocol.constants import DISTRIBUTION
from platoon.tools.console import enable_stack_dumps
from platoon.tools.exits import exit_on_error

__all__ = ["cli", "main"]

#: Every verb and the module under ``platoon.tools.commands`` that defines it.
COMMANDS: dict[str, str] = {
    "agent": "agent",
    "bench": "bench",
    "cat": "cat",
    "check": "check",
    "certs": "certs",
    "design": "design",
    "export": "export",
    "fault": "fault",
    "info": "info",
    "plot": "plot",
    "record": "record",
    "recover": "recover",
    "replay": "replay",
    "report": "report",
    "rerun": "rerun",
    "run": "run",
    "sweep": "sweep",
    "view": "view",
    "world": "world",
}


class _LazyGroup(click.Group):
    """A group that imports a verb's module only when that verb is used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module = importlib.import_module(f"platoon.tools.commands.{COMMANDS[name]}")
        command: click.Command = module.command
        return command


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name=DISTRIBUTION)
def cli() -> None:
    """Simulate and control platoons of wheeled mobile robots (LMI designs)."""


def main() -> None:
    """Console-script entry point."""
    enable_stack_dumps()
    with exit_on_error():
        cli(standalone_mode=True)
