"""``platoon bench``: the stack's figures on this machine against the bus's floor."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import click

from platoon.tools.bench.runner import FIGURES, FULL, QUICK, BenchError, render, run_bench
from platoon.tools.commands.options import (
    emit,
    json_option,
    quiet_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import EXIT_RUNTIME, exit_on_error, fail

__all__ = ["command"]


@click.command("bench")
@click.option("--quick", is_flag=True, help="A smoke run (N = 1, 3; one repetition; about 1 min).")
@click.option(
    "-o",
    "--out",
    "--output",
    "output",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("bench.json"),
    show_default=True,
    help="Write the figures here as JSON.",
)
@click.option(
    "--only",
    multiple=True,
    type=click.Choice(list(FIGURES)),
    help="Measure only this figure (repeatable).",
)
@click.option("--reps", type=click.IntRange(min=1), default=None, help="Repetitions per figure.")
@click.option(
    "--n",
    "ns",
    multiple=True,
    type=click.IntRange(min=1, max=64),
    help="Platoon sizes for the echo and lockstep figures (repeatable).",
)
@json_option
@quiet_option
@verbose_option
def command(
    quick: bool,
    output: Path,
    only: tuple[str, ...],
    reps: int | None,
    ns: tuple[int, ...],
    as_json: bool,
    quiet: bool,
    verbose: bool,
) -> None:
    """Benchmark the stack on this machine against the bus's own round-trip limit.

    Prints tables and writes JSON. Nothing is asserted: read the figures.
    """
    setup_logging(verbose)
    plan = QUICK if quick else FULL
    if reps is not None:
        plan = replace(plan, reps=reps)
    if ns:
        plan = replace(plan, ns=tuple(sorted(set(ns))))
    with exit_on_error("bench: "):
        try:
            result = run_bench(
                plan, only, note=lambda s: click.echo(f"platoon-bench: {s}", err=True)
            )
        except BenchError as exc:
            fail(f"bench: {exc}", EXIT_RUNTIME)
    output.write_text(json.dumps(result, indent=2) + "\n")
    if not (quiet or as_json):
        render(result)
    emit(result, f"wrote {output}", as_json=as_json)
