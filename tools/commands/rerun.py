"""``platoon rerun FILE``: run a log's scenario and seed again and compare the logs."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from platoon.tools.commands.options import out_option
from platoon.tools.exits import EXIT_CHECKS_FAILED, EXIT_RUNTIME, exit_on_error, fail

__all__ = ["command"]

#: Differences printed before the count.
_SHOWN_DIFFERENCES = 20


@click.command("rerun")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Where the new run goes [default: <FILE's folder>/rerun].")
def command(file: Path, out: Path | None) -> None:
    """Run a log's scenario and seed again (lockstep) and compare the new log with it."""
    from platoon.tools.log.rerun import rerun

    target = out if out is not None else file.parent / "rerun"
    with exit_on_error(interrupted="interrupted; every child process was stopped"):
        result = rerun(file, target)
    n = sum(result.compared.values())
    if result.identical:
        click.echo(
            f"identical: {n} messages compared on {len(result.compared)} keys; "
            f"new log {result.new_log}"
        )
        return
    if not result.differences:
        fail(
            "rerun: nothing to compare: the logs hold no meas, cmd or state messages", EXIT_RUNTIME
        )
    for line in result.differences[:_SHOWN_DIFFERENCES]:
        click.echo(f"differs: {line}")
    click.echo(f"DIFFERENT: {len(result.differences)} differences; new log {result.new_log}")
    sys.exit(EXIT_CHECKS_FAILED)
