"""``platoon sweep SCENARIO``: error against fault strength over seeds."""

from __future__ import annotations

import os
from pathlib import Path

import click

from platoon.protocol.faults import LINK_KINDS, LINKS
from platoon.protocol.scenario import load_scenario
from platoon.tools.commands.options import (
    emit,
    json_option,
    out_option,
    quiet_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import exit_on_error
from platoon.tools.sweep import (
    DEFAULT_TOLERANCE,
    SWEPT_PARAMETER,
    parse_set,
    parse_values,
    print_sweep,
    run_sweep,
    sweep_progress,
    write_sweep,
)

__all__ = ["command"]


@click.command("sweep")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--link", type=click.Choice(LINKS), required=True, help="Which direction.")
@click.option(
    "--kind", type=click.Choice([k for k in LINK_KINDS if k in SWEPT_PARAMETER]), required=True
)
@click.option("--values", "values_text", required=True, help="Comma-separated fault strengths.")
@click.option("--param", default=None, help="The parameter swept [default: p, or delay].")
@click.option("--robot", default="*", show_default=True, help="Robot id, or '*' for all.")
@click.option("--set", "fixed", multiple=True, metavar="KEY=VALUE", help="Other fault fields.")
@click.option("--seeds", type=click.IntRange(min=1), default=5, show_default=True)
@click.option(
    "--tolerance",
    type=click.FloatRange(min=0.0, min_open=True),
    default=DEFAULT_TOLERANCE,
    show_default=True,
    help="Converged: steady-state formation error at most this, m.",
)
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Worker processes.")
@click.option("--distributed", is_flag=True, help="Run each point with `platoon run`.")
@out_option("Output directory [default: out/sweep-<scenario>-<link>-<kind>].")
@click.option("--no-plots", is_flag=True, help="Skip sweep.png.")
@json_option
@quiet_option
@verbose_option
def command(
    scenario: Path,
    link: str,
    kind: str,
    values_text: str,
    param: str | None,
    robot: str,
    fixed: tuple[str, ...],
    seeds: int,
    tolerance: float,
    jobs: int | None,
    distributed: bool,
    out: Path | None,
    no_plots: bool,
    as_json: bool,
    quiet: bool,
    verbose: bool,
) -> None:
    """Run SCENARIO over a grid of fault strengths and seeds; tabulate and plot the error.

    \b
    Examples:
      platoon sweep scenarios/paper-5.2-formation-case2-printed.toml \\
          --link cmd --kind drop --values 0,0.1,0.2,0.4 --seeds 5
      platoon sweep S.toml --link cmd --kind delay --values 0,0.05,0.1 --set jitter=0.01
    """
    setup_logging(verbose)
    with exit_on_error("sweep: "):
        try:
            values = parse_values(values_text)
            extra = parse_set(fixed)
        except click.BadParameter as exc:
            raise click.UsageError(exc.message) from None
        param = param or SWEPT_PARAMETER[kind]
        fault = {"link": link, "robot": robot, "kind": kind, **extra}
        base = load_scenario(scenario)
        seed_list = [base.sim.seed + i for i in range(seeds)]
        out = out or Path("out") / f"sweep-{base.name}-{link}-{kind}"
        with sweep_progress(len(values) * len(seed_list), enabled=not (quiet or as_json)) as tick:
            points = run_sweep(
                scenario,
                fault,
                param,
                values,
                seed_list,
                tolerance=tolerance,
                jobs=jobs or min(2, os.cpu_count() or 1),
                distributed_out=out if distributed else None,
                on_point=tick,
            )
        result = write_sweep(
            base,
            fault,
            param,
            values,
            seed_list,
            points,
            out,
            tolerance=tolerance,
            distributed=distributed,
            plots=not no_plots,
        )
    if as_json:
        emit(result, "", as_json=True)
    else:
        print_sweep(
            base,
            fault,
            param,
            result["rows"],
            out,
            seeds=seeds,
            tolerance=tolerance,
            plots=not no_plots,
            quiet=quiet,
        )
