"""``platoon world SCENARIO``: serve a world by hand."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import (
    enable_zenoh_log,
    out_option,
    override_options,
    runtime_options,
    scenario_with_overrides,
    secure_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import exit_on_error

__all__ = ["command"]


@click.command("world")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--listen",
    "listen",
    multiple=True,
    metavar="ENDPOINT",
    help="Endpoint to listen on (repeatable) [default: tcp/127.0.0.1:7447, or "
    "tls/127.0.0.1:7447 with --secure].",
)
@click.option(
    "--mode",
    type=click.Choice(["peer", "router"]),
    default=None,
    help="Zenoh mode of the world's session (agents connect to it as clients) "
    "[default: peer; router with --secure].",
)
@secure_option
@click.option(
    "--run", "run_id", default="default", show_default=True, help="Run id for the bus keys."
)
@out_option("Write trajectory.npz and world.json here.")
@override_options
@runtime_options
@click.option("--expect-recorder", is_flag=True, help="Wait for `platoon record` before tick 0.")
@click.option(
    "--process-faults",
    is_flag=True,
    help="A launcher carries out process faults: it reads 'fault' status lines and "
    "acknowledges them on stdin (set by `platoon run`).",
)
@verbose_option
def command(
    scenario: Path,
    listen: tuple[str, ...],
    mode: str | None,
    secure: Path | None,
    run_id: str,
    out: Path | None,
    seed: int | None,
    noise_free: bool,
    clock: str,
    deadline_s: float,
    startup_timeout_s: float,
    policy: str,
    hold_s: float,
    expect_recorder: bool,
    process_faults: bool,
    verbose: bool,
) -> None:
    """Serve SCENARIO's world on the bus: integrate every robot, publish measurements."""
    from platoon.protocol.keys import check_run_id
    from platoon.tools.bus.config import hub_config
    from platoon.tools.bus.endpoints import default_endpoint
    from platoon.tools.launch.children import die_with_parent
    from platoon.world.process import WorldOptions, serve

    die_with_parent()
    setup_logging(verbose)
    enable_zenoh_log()
    with exit_on_error():
        check_run_id(run_id)
        scen = scenario_with_overrides(scenario, seed, noise_free)
        conf = hub_config(
            list(listen) or [default_endpoint(secure)],
            mode=mode or ("router" if secure else "peer"),
            secure=secure,
            run=run_id,
            robots=[r.id for r in scen.robots],
        )
        opts = WorldOptions(
            run=run_id,
            clock=clock,
            deadline_s=deadline_s,
            startup_timeout_s=startup_timeout_s,
            policy=policy,
            hold_s=hold_s,
            out_dir=out,
            seed=seed,
            noise_free=noise_free,
            expect_recorder=expect_recorder,
            process_faults=process_faults,
        )
        serve(conf, scen, opts, status=lambda word: click.echo(f"platoon-world {run_id}: {word}"))
