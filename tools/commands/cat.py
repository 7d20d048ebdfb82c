"""``platoon cat FILE``: print the decoded messages of a session log, one per line.

The selection, decoding and line formats are :mod:`platoon.tools.log.cat`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from platoon.tools.commands.options import setup_logging, verbose_option
from platoon.tools.exits import EXIT_BAD_INPUT, EXIT_OK, exit_on_error, fail

__all__ = ["command"]


@click.command("cat")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--keys",
    "include",
    multiple=True,
    metavar="GLOB",
    help="Print only keys (after platoon/<run>/) matching GLOB, e.g. 'state/*' (repeatable).",
)
@click.option(
    "--exclude",
    "exclude",
    multiple=True,
    metavar="GLOB",
    help="Do not print keys matching GLOB (repeatable).",
)
@click.option(
    "--start", "start_s", type=float, default=None, metavar="S", help="First sim second (t >= S)."
)
@click.option(
    "--end", "end_s", type=float, default=None, metavar="E", help="Last sim second (t <= E)."
)
@click.option(
    "-n",
    "--limit",
    "limit",
    type=click.IntRange(min=0),
    default=None,
    metavar="N",
    help="Print at most N messages.",
)
@click.option(
    "--json",
    "as_json",
    is_flag=True,
    help="One JSON object per message (JSON Lines): log_time_ns, publish_time_ns, key, type, "
    "message.",
)
@verbose_option
def command(
    file: Path,
    include: tuple[str, ...],
    exclude: tuple[str, ...],
    start_s: float | None,
    end_s: float | None,
    limit: int | None,
    as_json: bool,
    verbose: bool,
) -> None:
    """Print the decoded messages of FILE (a session log), one per line, in log order.

    Each line: the log time (sim s), the key and the decoded fields; with --json, one
    JSON object per message. A payload that does not decode is printed as UNDECODABLE
    with the reason. A salvaged file (recorder killed) is read as far as it goes.
    """
    from platoon.tools.log.cat import cat_lines, select
    from platoon.tools.log.export import Source
    from platoon.tools.log.selection import SelectionError, window_ns

    setup_logging(verbose)
    try:
        start_ns, end_ns = window_ns(start_s, end_s)
    except SelectionError as exc:
        fail(f"cat: {exc}", EXIT_BAD_INPUT)
    with exit_on_error("cat: "):
        src = Source.open(file)
    if not src.log.complete:
        from platoon.tools.log.info import STATE_BEING_WRITTEN, file_state

        state = file_state(src.log)
        why = (
            "is still being written (no summary yet)"
            if state["state"] == STATE_BEING_WRITTEN
            else "was not finished by its recorder (salvaged)"
        )
        click.echo(
            f"platoon: note: {file} {why}; read {state['bytes_read']} of "
            f"{state['bytes_in_file']} bytes ({len(src.log.messages)} messages)",
            err=True,
        )
    messages = select(src, include=include, exclude=exclude, start_ns=start_ns, end_ns=end_ns)
    if not messages:
        click.echo(
            f"platoon: note: no message of {file} matches the selection "
            f"({len(src.log.messages)} messages in the file)",
            err=True,
        )
        return
    printed = undecodable = 0
    write = sys.stdout.write
    try:
        for line in cat_lines(src, messages, as_json=as_json):
            if limit is not None and printed >= limit:
                break
            write(line.text + "\n")
            printed += 1
            undecodable += not line.decoded
        sys.stdout.flush()
    except BrokenPipeError:
        # The reader went away (`platoon cat x | head`): stop quietly. Point stdout at
        # /dev/null so that the interpreter's final flush does not complain either.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        sys.exit(EXIT_OK)
    if undecodable:
        click.echo(
            f"platoon: note: {undecodable} of the {printed} messages printed did not decode",
            err=True,
        )
