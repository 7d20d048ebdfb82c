"""``platoon recover FILE -o OUT``: a clean, indexed MCAP file from a salvaged one.

The reading and the loss accounting are :mod:`platoon.tools.log.recover`.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from platoon.tools.commands.options import (
    emit,
    json_option,
    out_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import EXIT_CHECKS_FAILED, exit_on_error

__all__ = ["command"]


@click.command("recover")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@out_option("The clean MCAP file to write (never FILE itself).", file=True, required=True)
@click.option("--force", is_flag=True, help="Overwrite an existing OUT.")
@json_option
@verbose_option
def command(file: Path, out: Path, force: bool, as_json: bool, verbose: bool) -> None:
    """Write everything readable of FILE (a salvaged, truncated or damaged MCAP file) to
    OUT, a clean MCAP file with its index and summary, and say what was lost.

    Exit 0 when nothing was lost, 1 when something was (OUT is written all the same).
    """
    from platoon.tools.log.recover import recover

    setup_logging(verbose)
    with exit_on_error("recover: ", path=out):
        result = recover(file, out, force=force)
    data = result.to_dict()
    if as_json:
        emit(data, "", as_json=True)
    else:
        _print(data)
    if result.lost:
        sys.exit(EXIT_CHECKS_FAILED)


def _print(d: dict[str, Any]) -> None:
    """The channel table, what was lost, and the summary line last."""
    from rich.table import Table

    from platoon.tools.console import wide_console

    console = wide_console()
    table = Table(title="messages per channel")
    for col in ("topic", "recovered", "lost"):
        table.add_column(col)
    for c in d["channels"]:
        lost = str(c["lost"]) if c["lost"] is not None else f"unknown (>= {c['lost_at_least']})"
        table.add_row(c["topic"], str(c["recovered"]), lost)
    console.print(table)
    for line in _losses(d):
        console.print(f"  {line}", highlight=False, markup=False)
    lost = d["messages_lost"]
    verdict = (
        "nothing lost"
        if not d["lost"]
        else (
            f"LOST {lost} messages"
            if lost is not None
            else f"LOST an unknown number of messages (at least {d['messages_lost_at_least']})"
        )
    )
    console.print(
        f"platoon-recover: {d['messages']} messages on {len(d['channels'])} channels, "
        f"{d['metadata']} metadata, {d['attachments']} attachments -> {d['output']}; {verdict}",
        highlight=False,
        markup=False,
    )


def _losses(d: dict[str, Any]) -> list[str]:
    """One line per thing lost."""
    lines = []
    if d["being_written"]:
        lines.append(
            "the source is still being written (a recorder holds its lock): OUT has "
            "what was written so far"
        )
    if d["truncated"]:
        lines.append(
            f"truncated: the data section has no end record; {d['tail_bytes']} bytes after "
            f"the last good record (offset {d['read_bytes']}) could not be read"
        )
    for c in d["skipped_chunks"]:
        held = (
            "its messages are not indexed"
            if c["lost"] is None
            else f"{sum(c['lost'].values())} messages"
        )
        lines.append(f"skipped the chunk at offset {c['offset']}: {c['reason']} ({held})")
    for r in d["skipped_records"]:
        lines.append(f"skipped the {r['kind']} record at offset {r['offset']}: {r['reason']}")
    lines.extend(d["notes"])
    return lines
