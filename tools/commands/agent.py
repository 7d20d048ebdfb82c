"""``platoon agent --robot ID``: one robot's controller (several robots: one process each)."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import (
    connect_option,
    connect_timeout_option,
    enable_zenoh_log,
    fetch_timeout_option,
    override_options,
    secure_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import exit_on_error

__all__ = ["command"]


@click.command("agent")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path), required=False)
@click.option(
    "--robot",
    "robots",
    required=True,
    multiple=True,
    help="Id of the robot this agent controls. Repeated: one agent process per robot, "
    "forked from this one once it has imported the numerical stack.",
)
@connect_option
@connect_timeout_option
@secure_option
@click.option("--run", "run_id", default=None, help="Run id [default: the only run that answers].")
@click.option(
    "--controller",
    default=None,
    metavar="MODULE:CLASS",
    help="Run this controller instead of the scenario's (package.module:Class or "
    "file.py:Class; docs/controllers.md).",
)
@override_options
@fetch_timeout_option
@verbose_option
def command(
    scenario: Path | None,
    robots: tuple[str, ...],
    connect: tuple[str, ...],
    connect_timeout_s: float,
    secure: Path | None,
    run_id: str | None,
    controller: str | None,
    seed: int | None,
    noise_free: bool,
    fetch_timeout_s: float,
    verbose: bool,
) -> None:
    """Control one robot: solve its gains, then answer every measurement with (a, omega).

    Without SCENARIO the agent fetches the scenario from the world. With --robot given
    several times, each robot gets its own agent process (its own session and LMI solve),
    forked from this one; this one waits for them all.
    """
    from platoon.tools.launch.agent import AgentCommand, agent_main
    from platoon.tools.launch.children import die_with_parent

    die_with_parent()
    setup_logging(verbose)
    enable_zenoh_log()
    cmds = [
        AgentCommand(
            robot=robot,
            scenario=None if scenario is None else str(scenario),
            connect=connect,
            connect_timeout_s=connect_timeout_s,
            secure=None if secure is None else str(secure),
            run=run_id,
            controller=controller,
            seed=seed,
            noise_free=noise_free,
            fetch_timeout_s=fetch_timeout_s,
            verbose=verbose,
        )
        for robot in robots
    ]
    with exit_on_error(f"agent {robots[0]}: " if len(robots) == 1 else "agent: "):
        if len(set(robots)) != len(robots):
            raise click.BadParameter("a robot is given twice", param_hint="--robot")
        if controller is not None:  # fail before waiting for a world, not after
            from platoon.agents.controller import load_controller

            load_controller(controller, Path.cwd())
        scen = cmds[0].load_scenario()  # a bad file fails once, here
    if len(cmds) == 1:
        agent_main(cmds[0], scen)
        return
    from platoon.tools.launch.template import fork_each

    fork_each({c.robot: (c.title(), lambda c=c: agent_main(c, scen)) for c in cmds})
