"""``platoon rerun FILE``: run a log's scenario and seed again and compare the logs."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from platoon.tools.commands.options import (
    emit,
    json_option,
    out_option,
    quiet_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import EXIT_CHECKS_FAILED, EXIT_RUNTIME, exit_on_error, fail

__all__ = ["command"]

#: Differences printed before the count.
_SHOWN_DIFFERENCES = 20


@click.command("rerun")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Where the new run goes [default: <FILE's folder>/rerun].")
@json_option
@quiet_option
@verbose_option
def command(file: Path, out: Path | None, as_json: bool, quiet: bool, verbose: bool) -> None:
    """Run a log's scenario and seed again (lockstep) and compare the new log with it."""
    from platoon.tools.log.rerun import rerun

    setup_logging(verbose)
    target = out if out is not None else file.parent / "rerun"
    with exit_on_error(interrupted="interrupted; every child process was stopped"):
        result = rerun(file, target)
    n = sum(result.compared.values())
    data = {
        "identical": result.identical,
        "compared": result.compared,
        "differences": result.differences,
        "new_log": str(result.new_log),
    }
    if result.identical:
        line = f"identical: {n} messages compared on {len(result.compared)} keys; new log "
        emit(data, line + str(result.new_log), as_json=as_json)
        return
    if not result.differences:
        fail(
            "rerun: nothing to compare: the logs hold no meas, cmd or state messages", EXIT_RUNTIME
        )
    if not (quiet or as_json):
        for line in result.differences[:_SHOWN_DIFFERENCES]:
            click.echo(f"differs: {line}")
    line = f"DIFFERENT: {len(result.differences)} differences; new log {result.new_log}"
    emit(data, line, as_json=as_json)
    sys.exit(EXIT_CHECKS_FAILED)
