"""``platoon check FILE.mcap``: recompute a run's verdict from its session log alone."""

from __future__ import annotations

import json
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
    verdict_options,
)
from platoon.tools.exits import exit_on_error, verdict_exit

__all__ = ["command"]


@click.command("check")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Also write the recomputed summary.json here.", file=True)
@verdict_options
@json_option
@quiet_option
@verbose_option
def command(
    file: Path,
    out: Path | None,
    allow_failed_checks: bool,
    allow_not_verified: bool,
    as_json: bool,
    quiet: bool,
    verbose: bool,
) -> None:
    """Check the theory's guarantees on a recorded session and exit with its verdict.

    Prints the same tables and verdict as `platoon run`: PASSED exits 0, FAILED 1,
    NOT VERIFIED 8 (docs/verdicts.md).
    """
    from platoon.tools.console import json_safe
    from platoon.tools.log.check import summarise_log
    from platoon.tools.log.reader import open_log
    from platoon.tools.log.session import load_run
    from platoon.tools.runner import report

    setup_logging(verbose)
    with exit_on_error("check: ", path=out):
        summary = summarise_log(load_run(open_log(file)))
        if out is not None:
            out.write_text(
                json.dumps(json_safe(summary.to_dict()), indent=2, allow_nan=False) + "\n"
            )
    if as_json:
        emit(summary.to_dict(), "", as_json=True)
    else:
        if summary.extra.get("salvaged"):
            click.echo(f"note: {file} was salvaged; missing ticks are outside every window")
        report(summary, None, quiet)
    status = verdict_exit(
        summary.verdict, allow_failed=allow_failed_checks, allow_not_verified=allow_not_verified
    )
    if status:
        sys.exit(status)
