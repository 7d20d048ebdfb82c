"""``platoon agent --robot ID``: one robot's controller."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import (
    connect_option,
    connect_timeout_option,
    fetch_timeout_option,
    override_options,
    scenario_with_overrides,
    secure_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import exit_on_error

__all__ = ["command"]


@click.command("agent")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path), required=False)
@click.option("--robot", required=True, help="Id of the robot this agent controls.")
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
    robot: str,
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

    Without SCENARIO the agent fetches the scenario from the world.
    """
    from platoon.agents.process import AgentOptions, serve
    from platoon.tools.bus.config import client_config
    from platoon.tools.bus.endpoints import default_endpoint
    from platoon.tools.bus.security import robot_identity
    from platoon.tools.launch.children import die_with_parent

    die_with_parent()
    setup_logging(verbose)
    with exit_on_error(f"agent {robot}: "):
        if controller is not None:  # fail before waiting for a world, not after
            from platoon.agents.controller import load_controller

            load_controller(controller, Path.cwd())
        scen = None if scenario is None else scenario_with_overrides(scenario, seed, noise_free)
        identity = None if secure is None else robot_identity(robot)
        conf = client_config(
            list(connect) or [default_endpoint(secure)],
            timeout_s=connect_timeout_s,
            secure=secure,
            identity=identity,
        )
        opts = AgentOptions(
            robot=robot, run=run_id, fetch_timeout_s=fetch_timeout_s, controller=controller
        )
        serve(conf, opts, scen, status=lambda word: click.echo(f"platoon-agent {robot}: {word}"))
