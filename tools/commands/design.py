"""``platoon design``: solve or certify one gain from the command line."""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING

import click
from rich.table import Table

from platoon.protocol.errors import DesignParameterError
from platoon.protocol.scenario import parse_design
from platoon.tools.commands.options import emit, json_option, setup_logging, verbose_option
from platoon.tools.console import wide_console
from platoon.tools.exits import EXIT_CHECKS_FAILED, exit_on_error

if TYPE_CHECKING:
    from platoon.agents.lmi import GainResult

__all__ = ["command", "parse_gain", "print_design", "run_design"]


def run_design(
    *,
    method: str | None,
    K: list[list[float]] | None,
    alpha: float | None,
    eta: float | None,
    mu1: float | None,
    mu2: float | None,
    b: float | None,
    delta_e: float | None,
    margin: float | None,
) -> GainResult:
    # cvxpy takes about 0.6 s to import: only when a design is solved, not for --help.
    from platoon.agents.lmi import design_from_spec

    """Run the design or verification the flags ask for.

    The flags form a design table exactly like a scenario's ``design`` table, validated by
    the same schema (:func:`platoon.protocol.scenario.parse_design`), so the CLI and
    scenario files accept and reject the same parameter sets. What is checked here is only
    how the flags combine.
    """
    if K is not None and method is not None:
        raise DesignParameterError("give either --method or --verify-gain, not both")
    if K is None and method is None:
        raise DesignParameterError("give --method decay|input-bound|noise, or --verify-gain KP,KV")
    if K is not None and alpha is None:
        raise DesignParameterError("--verify-gain needs --alpha (the LMIs to verify contain it)")
    if delta_e is not None and b is None:
        raise DesignParameterError(
            "--delta-e needs --b (it feeds the noise bound of the noise LMI)"
        )
    given = {"K": K, "alpha": alpha, "eta": eta, "mu1": mu1, "mu2": mu2, "b": b, "margin": margin}
    table = {"method": "gain" if K is not None else method}
    table.update({name: value for name, value in given.items() if value is not None})
    return design_from_spec(parse_design(table, "design"), delta_e=delta_e)


def print_design(result: GainResult) -> None:
    """Print K, P and the certificate of a design as tables."""
    console = wide_console()
    cert = result.certificate
    console.print(f"[bold]method[/]: {result.method}   [bold]certified[/]: {cert.certified}")
    for name, matrix in (("K", result.K), ("P", result.P)):
        table = Table(title=name, show_header=False)
        for row in matrix:
            table.add_row(*("—" if not math.isfinite(x) else f"{x: .6g}" for x in row))
        console.print(table)
    table = Table(title="certificate", show_header=False)
    # The terminal is an edge: the certificate's fields as its JSON form spells them.
    for key, value in cert.to_dict().items():
        if key == "lmi_margins":
            value = ", ".join(f"{k}={v:.3g}" for k, v in value.items())
        elif key == "closed_loop_eigenvalues":
            value = ", ".join(f"{re:.4g}{im:+.4g}j" for re, im in value)
        table.add_row(key, str(value))
    console.print(table)


def parse_gain(text: str) -> list[list[float]]:
    """``KP,KV`` → the paper's structured K, or 8 numbers → K row by row."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise DesignParameterError(
            f"--verify-gain: {text!r} is not a comma-separated list of numbers"
        ) from None
    if len(values) == 2:
        kp, kv = values
        return [[kp, 0.0, kv, 0.0], [0.0, kp, 0.0, kv]]
    if len(values) == 8:
        return [values[:4], values[4:]]
    raise DesignParameterError(
        "--verify-gain: expected KP,KV (2 numbers) or the 8 entries of K row by row, "
        f"got {len(values)}"
    )


@click.command("design")
@click.option(
    "--method",
    type=click.Choice(["decay", "input-bound", "noise"]),
    default=None,
    help="Design method (theory.md §3).",
)
@click.option(
    "--verify-gain",
    "verify",
    default=None,
    metavar="KP,KV",
    help="Certify an explicit gain instead: KP,KV or the 8 entries of K.",
)
@click.option(
    "--alpha",
    type=float,
    default=None,
    help="Decay rate of V (Theorem 1); ||e|| decays at alpha/2.",
)
@click.option("--eta", type=float, default=None, help="Bound on ||K e|| (Theorem 2).")
@click.option("--mu1", type=float, default=None, help="Position-error box half-width (Theorem 2).")
@click.option("--mu2", type=float, default=None, help="Velocity-error box half-width (Theorem 2).")
@click.option("--b", "b", type=float, default=None, help="Noise weight b of Lemma 1.")
@click.option(
    "--delta-e",
    type=float,
    default=None,
    help="Noise bound Delta_e = max ||delta||^2, for the error bound.",
)
@click.option("--margin", type=float, default=None, help="Strictness margin of the LMIs.")
@json_option
@verbose_option
def command(
    method: str | None,
    verify: str | None,
    alpha: float | None,
    eta: float | None,
    mu1: float | None,
    mu2: float | None,
    b: float | None,
    delta_e: float | None,
    margin: float | None,
    as_json: bool,
    verbose: bool,
) -> None:
    """Solve an LMI design, or certify a gain, and print K, P and the certificate."""
    setup_logging(verbose)
    with exit_on_error():
        result = run_design(
            method=method,
            K=parse_gain(verify) if verify is not None else None,
            alpha=alpha,
            eta=eta,
            mu1=mu1,
            mu2=mu2,
            b=b,
            delta_e=delta_e,
            margin=margin,
        )
    if as_json:
        emit(result.to_dict(), "", as_json=True)
    else:
        print_design(result)
    if verify is not None and not result.certificate.certified:
        sys.exit(EXIT_CHECKS_FAILED)
