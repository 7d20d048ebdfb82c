"""``platoon info FILE``: what a session log holds."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import emit, json_option, setup_logging, verbose_option
from platoon.tools.exits import exit_on_error

__all__ = ["command"]


@click.command("info")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@json_option
@verbose_option
def command(file: Path, as_json: bool, verbose: bool) -> None:
    """Describe a session log: run, scenario, channels (count, rate, gaps), events."""
    from platoon.tools.log.info import describe, print_info

    setup_logging(verbose)

    with exit_on_error():
        data = describe(file)
    if as_json:
        emit(data, "", as_json=True)
    else:
        print_info(data)
