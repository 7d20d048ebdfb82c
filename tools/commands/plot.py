"""``platoon plot FILE -o DIR``: a run's figures from its log alone."""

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


@click.command("plot")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Directory for the figures (PNG and SVG).", required=True)
@json_option
@verbose_option
def command(file: Path, out: Path, as_json: bool, verbose: bool) -> None:
    """Draw the run's figures (as `platoon run` does) from a session log alone."""
    from platoon.tools.log.check import summarise_log
    from platoon.tools.log.reader import open_log
    from platoon.tools.log.session import load_run
    from platoon.tools.report.plots import make_plots

    setup_logging(verbose)
    with exit_on_error("plot: ", path=out):
        rec = load_run(open_log(file))
        traj = rec.trajectory()
        # The bound the verdict certified, as `platoon run` draws it: never the published.
        summary = summarise_log(rec)
        eta = {rid: r.eta for rid, r in summary.robots.items()}
        sigma = {r.id: r.sigma for r in rec.scenario.robots if not r.is_leader}
        limits = (rec.scenario.limits.accel, rec.scenario.limits.omega)
        written = make_plots(
            traj, out, title=rec.scenario.name, eta=eta, sigma=sigma, limits=limits
        )
    note = "" if rec.log.complete else " (from a salvaged file)"
    result = {"figures": [str(p) for p in written], "salvaged": not rec.log.complete}
    count = sum(1 for p in written if p.suffix == ".png")
    emit(result, f"wrote {count} figures (PNG and SVG) to {out}{note}", as_json=as_json)
