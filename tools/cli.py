"""The ``platoon`` command line.

Every error a user can cause ends as one line on stderr and a documented exit
status (docs/cli.md), never a traceback:

====  ==========================================================
0     success; every guarantee check passed
1     a guarantee check failed (``run``), or a gain did not certify (``design --verify-gain``)
2     bad input: a bad scenario file, flag or value
3     an LMI design is infeasible or its solver failed
4     the run itself failed (a step-contract violation)
====  ==========================================================
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, NoReturn

import click

from protocol.errors import DesignError, PlatoonError, ScenarioError, StepContractError

__all__ = ["main"]

EXIT_OK = 0
EXIT_CHECKS_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DESIGN = 3
EXIT_RUNTIME = 4


def _fail(message: str, status: int) -> NoReturn:
    click.echo(f"platoon: error: {message}", err=True)
    sys.exit(status)


def _exit_status(exc: PlatoonError) -> int:
    if isinstance(exc, DesignError):
        return EXIT_DESIGN
    if isinstance(exc, StepContractError):
        return EXIT_RUNTIME
    return EXIT_BAD_INPUT


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="platoon")
def cli() -> None:
    """Simulate and control platoons of wheeled mobile robots (LMI designs)."""


@cli.command()
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--in-process",
    "in_process",
    is_flag=True,
    help="Run world and agents in this process (the reference run).",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output directory [default: out/<scenario name>].",
)
@click.option(
    "--seed", type=click.IntRange(min=0), default=None, help="Override the scenario's seed."
)
@click.option(
    "--noise-free", is_flag=True, help="Turn every sensor's noise off (enables the decay checks)."
)
@click.option("--no-plots", is_flag=True, help="Skip the PNG figures.")
@click.option(
    "--allow-failed-checks", is_flag=True, help="Exit 0 even when a guarantee check fails."
)
@click.option("--quiet", "-q", is_flag=True, help="Print only the final line.")
def run(
    scenario: Path,
    in_process: bool,
    out_dir: Path | None,
    seed: int | None,
    noise_free: bool,
    no_plots: bool,
    allow_failed_checks: bool,
    quiet: bool,
) -> None:
    """Run SCENARIO and write summary.json, trajectory.npz and plots to --out."""
    from tools.run_cmd import run_scenario

    if not in_process:
        _fail(
            "the distributed runtime is not built yet (issue 'Distributed runtime'); "
            "use --in-process",
            EXIT_BAD_INPUT,
        )
    try:
        passed = run_scenario(
            scenario,
            out_dir=out_dir,
            seed=seed,
            noise_free=noise_free,
            plots=not no_plots,
            quiet=quiet,
        )
    except PlatoonError as exc:
        _fail(str(exc), _exit_status(exc))
    if not passed and not allow_failed_checks:
        sys.exit(EXIT_CHECKS_FAILED)


def _parse_gain(text: str) -> list[list[float]]:
    """``KP,KV`` → the paper's structured K, or 8 numbers → K row by row."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers") from None
    if len(values) == 2:
        kp, kv = values
        return [[kp, 0.0, kv, 0.0], [0.0, kp, 0.0, kv]]
    if len(values) == 8:
        return [values[:4], values[4:]]
    raise click.BadParameter(
        f"expected KP,KV (2 numbers) or the 8 entries of K row by row, got {len(values)}"
    )


@cli.command()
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
@click.option(
    "--json", "as_json", is_flag=True, help="Print one JSON object with K, P and certificate."
)
def design(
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
) -> None:
    """Solve an LMI design, or certify a gain, and print K, P and the certificate."""
    from tools.design_cmd import run_design

    try:
        K = _parse_gain(verify) if verify is not None else None
        result = run_design(
            method=method,
            K=K,
            alpha=alpha,
            eta=eta,
            mu1=mu1,
            mu2=mu2,
            b=b,
            delta_e=delta_e,
            margin=margin,
        )
    except click.BadParameter as exc:
        _fail(f"--verify-gain: {exc.message}", EXIT_BAD_INPUT)
    except PlatoonError as exc:
        _fail(str(exc), _exit_status(exc))
    data: dict[str, Any] = result.to_dict()
    if as_json:
        click.echo(json.dumps(data))
    else:
        from tools.design_cmd import print_design

        print_design(data)
    if verify is not None and not data["certificate"]["certified"]:
        sys.exit(EXIT_CHECKS_FAILED)


def main() -> None:
    """Console-script entry point."""
    try:
        cli(standalone_mode=True)
    except ScenarioError as exc:  # pragma: no cover - commands catch their own
        _fail(str(exc), EXIT_BAD_INPUT)
    except KeyboardInterrupt:
        _fail("interrupted", 130)
