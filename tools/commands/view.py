"""``platoon view --run ID``: serve a running platoon to the Foxglove app, live."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import (
    connect_option,
    connect_timeout_option,
    emit,
    fetch_timeout_option,
    json_option,
    override_options,
    scenario_with_overrides,
    secure_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import exit_on_error
from platoon.tools.view import DEFAULT_VIEW_HOST, DEFAULT_VIEW_PORT

__all__ = ["command"]


@click.command("view")
@click.argument(
    "scenario_file",
    metavar="[SCENARIO]",
    required=False,
    type=click.Path(dir_okay=False, path_type=Path),
)
@click.option("--run", "run_id", required=True, help="Run id to watch.")
@connect_option
@connect_timeout_option
@secure_option
@click.option(
    "--host",
    default=DEFAULT_VIEW_HOST,
    show_default=True,
    help="Address the Foxglove WebSocket server listens on (0.0.0.0: every interface).",
)
@click.option(
    "--port",
    type=click.IntRange(0, 65535),
    default=DEFAULT_VIEW_PORT,
    show_default=True,
    help="Its port (0: any free port; the ready line names it).",
)
@click.option(
    "--log",
    "log_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Take the scenario from this session log instead of the world (for a replay).",
)
@click.option(
    "--wait-client",
    is_flag=True,
    help="Wait for a Foxglove client to subscribe, print 'watched', then join the bus "
    "(without SCENARIO or --log: once it has the world's scenario).",
)
@override_options
@fetch_timeout_option
@json_option
@verbose_option
def command(
    scenario_file: Path | None,
    run_id: str,
    connect: tuple[str, ...],
    connect_timeout_s: float,
    secure: Path | None,
    host: str,
    port: int,
    log_file: Path | None,
    wait_client: bool,
    seed: int | None,
    noise_free: bool,
    fetch_timeout_s: float,
    as_json: bool,
    verbose: bool,
) -> None:
    """Serve run --run's bus to the Foxglove app over its WebSocket protocol, live.

    Without SCENARIO (or --log) the view asks the world for the scenario; with one, it
    serves its channels before the world is up (so --wait-client can wait before it).

    Open the app's "Foxglove WebSocket" connection on the printed ws:// address: a 3D
    scene (robots, targets, formation, paths, reference), per-robot pose, error and
    commands, the checks so far, and the bus and fault events. The view ends when the
    world does (or on Ctrl-C).

    \b
    Examples:
      platoon view --run demo
      platoon view --run demo --connect tcp/10.0.0.5:7447 --host 0.0.0.0 --port 8765
    """
    from platoon.protocol.keys import check_run_id
    from platoon.tools.bus.config import client_config
    from platoon.tools.bus.endpoints import default_endpoint
    from platoon.tools.bus.security import RECORDER
    from platoon.tools.launch.children import die_with_parent
    from platoon.tools.view.live import ViewOptions, serve_view

    die_with_parent()
    setup_logging(verbose)
    with exit_on_error("view: "):
        check_run_id(run_id)
        scenario = None
        if scenario_file is not None and log_file is not None:
            raise click.UsageError("give SCENARIO or --log, not both")
        if scenario_file is not None:
            scenario = scenario_with_overrides(scenario_file, seed, noise_free)
        elif seed is not None or noise_free:
            raise click.UsageError("--seed and --noise-free apply to a SCENARIO file")
        if log_file is not None:
            from platoon.tools.log.reader import open_log
            from platoon.tools.log.session import load_run

            scenario = load_run(open_log(log_file)).scenario
        # The view only reads, as the recorder does: it uses the recorder's identity.
        conf = client_config(
            list(connect) or [default_endpoint(secure)],
            timeout_s=connect_timeout_s,
            secure=secure,
            identity=RECORDER,
        )
        opts = ViewOptions(
            run=run_id,
            host=host,
            port=port,
            scenario=scenario,
            fetch_timeout_s=fetch_timeout_s,
            wait_client=wait_client,
        )
        stats = serve_view(
            conf,
            opts,
            status=lambda word: click.echo(f"platoon-view {run_id}: {word}", err=as_json),
        )
    line = (
        f"platoon-view {run_id}: {stats.states} states shown, {stats.scenes} scenes, "
        f"{stats.dropped} samples dropped"
    )
    emit({"run": run_id, **stats.to_dict()}, line, as_json=as_json)
