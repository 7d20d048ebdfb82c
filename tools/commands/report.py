"""``platoon report DIR_OR_LOG``: a run's self-contained HTML report."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import (
    emit,
    json_option,
    out_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import exit_on_error

__all__ = ["command"]


@click.command("report")
@click.argument("source", metavar="DIR_OR_LOG", type=click.Path(path_type=Path))
@out_option(
    "The HTML file [default: DIR/report.html for a run directory, "
    "LOG's folder/<LOG's name>.report.html for a log].",
    file=True,
)
@click.option("--no-figures", is_flag=True, help="Leave the figures out (a faster, smaller page).")
@json_option
@verbose_option
def command(source: Path, out: Path | None, no_figures: bool, as_json: bool, verbose: bool) -> None:
    """Write the HTML report of a run directory (summary.json, trajectory.npz) or a log.

    The page is self-contained: the verdict and what it means, the checks with their
    limits, coverage and notes, per-robot figures and results, the timeline of faults
    and events, the bus counters and the command that runs the scenario again. From a
    session log the summary is recomputed as `platoon check` does.
    """
    from platoon.tools.report.html import REPORT_NAME, load_dir, load_log, write_report
    from platoon.tools.runner import verdict_lines

    setup_logging(verbose)
    with exit_on_error("report: ", path=out):
        if source.is_file() and source.name == "summary.json":
            source = source.parent
        if source.is_dir():
            record = load_dir(source)
            default = source / REPORT_NAME
        elif source.is_file():
            record = load_log(source)
            default = source.with_name(f"{source.stem}.report.html")
        else:
            raise click.BadParameter(
                f"{source}: no such run directory or log", param_hint="DIR_OR_LOG"
            )
        path = write_report(
            out or default, record, verdict_lines(record.summary), figures=not no_figures
        )
    s = record.summary
    result = {
        "report": str(path),
        "source": str(source),
        "verdict": s.verdict,
        "robots": list(s.robots),
        "figures": not no_figures and record.trajectory is not None,
        "bytes": path.stat().st_size,
    }
    emit(result, f"wrote {path} ({s.verdict}, {len(s.robots)} robots)", as_json=as_json)
