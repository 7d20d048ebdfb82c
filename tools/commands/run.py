"""``platoon run SCENARIO``: the main job, distributed or in-process."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from platoon.tools.commands.options import (
    emit,
    json_option,
    out_option,
    override_options,
    quiet_option,
    runtime_options,
    secure_option,
    setup_logging,
    verbose_option,
    verdict_options,
    view_address,
    view_options,
)
from platoon.tools.exits import exit_on_error, verdict_exit
from platoon.tools.launch import AGENT_STARTS, DEFAULT_AGENT_START

__all__ = ["command"]


@click.command("run")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--in-process",
    "in_process",
    is_flag=True,
    help="Run world and agents in this process (the reference run).",
)
@out_option("Output directory [default: out/<scenario name>].")
@override_options
@runtime_options
@click.option(
    "--run", "run_id", default=None, help="Run id for the bus keys [default: <name>-<random>]."
)
@click.option(
    "--listen",
    default=None,
    metavar="ENDPOINT",
    help="Where the world listens [default: a free port on 127.0.0.1].",
)
@click.option(
    "--no-record", is_flag=True, help="Distributed: do not record the bus to DIR/session.mcap."
)
@secure_option
@click.option("--no-plots", is_flag=True, help="Skip the figures (PNG, SVG), also in report.html.")
@click.option(
    "--agent-command",
    "agent_commands",
    multiple=True,
    metavar="ROBOT=COMMAND",
    help="Distributed: start COMMAND instead of our agent for ROBOT (repeatable); "
    "{robot}, {run}, {connect} and {scenario} are substituted (docs/controllers.md).",
)
@click.option(
    "--agent-start",
    type=click.Choice(AGENT_STARTS),
    default=DEFAULT_AGENT_START,
    show_default=True,
    help="Distributed: fork our agents from one process that imported the numerical "
    'stack once, or start each from scratch (docs/performance.md, "Start-up").',
)
@view_options("the run")
@click.option(
    "--view-wait",
    is_flag=True,
    help="With --view: start the run only once a Foxglove client is watching.",
)
@verdict_options
@json_option
@quiet_option
@verbose_option
def command(
    scenario: Path,
    in_process: bool,
    out: Path | None,
    seed: int | None,
    noise_free: bool,
    clock: str,
    deadline_s: float,
    startup_timeout_s: float,
    policy: str,
    hold_s: float,
    run_id: str | None,
    listen: str | None,
    no_record: bool,
    secure: Path | None,
    no_plots: bool,
    agent_commands: tuple[str, ...],
    agent_start: str,
    view: bool,
    view_host: str,
    view_port: int,
    view_wait: bool,
    allow_failed_checks: bool,
    allow_not_verified: bool,
    as_json: bool,
    quiet: bool,
    verbose: bool,
) -> None:
    """Run SCENARIO and write summary.json, trajectory.npz and plots to --out.

    By default the world and one agent per robot run as separate processes on a Zenoh
    bus; --in-process runs the reference loop in this process instead.
    """
    from platoon.tools.api import run
    from platoon.tools.runner import report

    setup_logging(verbose)

    with exit_on_error(interrupted="interrupted; every child process was stopped"):
        commands = dict(_agent_command(item) for item in agent_commands)
        if len(commands) != len(agent_commands):
            raise click.BadParameter("a robot is given twice", param_hint="--agent-command")
        result = run(
            scenario,
            in_process=in_process,
            out=out,
            seed=seed,
            noise_free=noise_free,
            plots=not no_plots,
            record=not no_record,
            clock=clock,
            policy=policy,
            hold_s=hold_s,
            deadline_s=deadline_s,
            startup_timeout_s=startup_timeout_s,
            run_id=run_id,
            listen=listen,
            secure=secure,
            agent_commands=commands,
            agent_start=agent_start,
            progress=not (quiet or as_json),
            view=view_address(view, view_host, view_port, view_wait=view_wait),
            view_wait=view_wait,
            # The view's address goes to stderr at once: the user opens it while the run goes.
            status=lambda line: click.echo(f"platoon-run: {line}", err=True),
        )
    if as_json:
        emit(result.summary.to_dict(), "", as_json=True)
    else:
        report(result.summary, result.out_dir, quiet)
    status = verdict_exit(
        result.verdict, allow_failed=allow_failed_checks, allow_not_verified=allow_not_verified
    )
    if status:
        sys.exit(status)


def _agent_command(item: str) -> tuple[str, str]:
    """``ROBOT=COMMAND`` → ``(robot, command)``."""
    robot, sep, command = item.partition("=")
    if not sep or not robot or not command.strip():
        raise click.BadParameter(f"{item!r} is not ROBOT=COMMAND", param_hint="--agent-command")
    return robot, command
