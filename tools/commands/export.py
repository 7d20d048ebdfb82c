"""``platoon export FILE``: a session log as CSV files or as JSON MCAP."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import emit, json_option, setup_logging, verbose_option
from platoon.tools.exits import exit_on_error
from platoon.tools.log.export import (
    Source,
    check_output,
    default_output,
    export_csv,
    export_json,
    summary_line,
)

__all__ = ["command"]


@click.command("export")
@click.argument("file", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["csv", "json"]),
    required=True,
    help="csv: a directory of CSV files, one per channel; json: an MCAP file of JSON "
    "messages, with foxglove.PosesInFrame poses.",
)
@click.option(
    "-o",
    "--out",
    "--output",
    "out",
    type=click.Path(path_type=Path),
    default=None,
    help="Output directory (csv) or file (json) [default: FILE-csv/ or FILE-json.mcap].",
)
@click.option(
    "--force", is_flag=True, help="Overwrite an existing output (csv: replace its CSV files)."
)
@json_option
@verbose_option
def command(
    file: Path, fmt: str, out: Path | None, force: bool, as_json: bool, verbose: bool
) -> None:
    """Export a session log (platoon record's MCAP file) as CSV files or as JSON MCAP."""
    setup_logging(verbose)
    target = out if out is not None else default_output(file, fmt)
    with exit_on_error("export: ", path=target):
        check_output(file, target, fmt, force)  # before reading a large log
        src = Source.open(file)
        if not src.log.complete:
            click.echo(
                f"platoon: note: {file} was not finished by its recorder; salvaged "
                f"{src.log.salvaged_bytes} of {src.log.file_bytes} bytes "
                f"({len(src.log.messages)} messages)",
                err=True,
            )
        export = export_csv if fmt == "csv" else export_json
        result = export(src, target, force=force)
    emit(result.to_dict(), summary_line(src, fmt, result), as_json=as_json)
