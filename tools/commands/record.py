"""``platoon record --run ID -o FILE.mcap``: record a run's bus traffic."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import (
    connect_option,
    connect_timeout_option,
    emit,
    enable_zenoh_log,
    fetch_timeout_option,
    json_option,
    out_option,
    secure_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import exit_on_error

__all__ = ["command"]


@click.command("record")
@click.option("--run", "run_id", required=True, help="Run id to record.")
@out_option("The MCAP file to write.", file=True, required=True)
@connect_option
@connect_timeout_option
@secure_option
@click.option(
    "--stats",
    "stats_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the per-key counts and gaps to this JSON file.",
)
@fetch_timeout_option
@json_option
@verbose_option
def command(
    run_id: str,
    out: Path,
    connect: tuple[str, ...],
    connect_timeout_s: float,
    secure: Path | None,
    stats_path: Path | None,
    fetch_timeout_s: float,
    as_json: bool,
    verbose: bool,
) -> None:
    """Record run --run's bus traffic to an MCAP file until the world leaves (or Ctrl-C)."""
    from platoon.protocol.keys import check_run_id
    from platoon.tools.bus.config import client_config
    from platoon.tools.bus.endpoints import default_endpoint
    from platoon.tools.bus.security import RECORDER
    from platoon.tools.launch.children import die_with_parent
    from platoon.tools.log.recorder import record

    die_with_parent()
    setup_logging(verbose)
    if not as_json:  # Zenoh's log goes to stdout, where --json prints its one object
        enable_zenoh_log()
    with exit_on_error("record: "):
        check_run_id(run_id)
        conf = client_config(
            list(connect) or [default_endpoint(secure)],
            timeout_s=connect_timeout_s,
            secure=secure,
            identity=RECORDER,
        )
        stats = record(
            conf,
            run_id,
            out,
            stats_path=stats_path,
            fetch_timeout_s=fetch_timeout_s,
            # With --json, stdout holds only the result; the status lines go to stderr.
            status=lambda word: click.echo(f"platoon-record {run_id}: {word}", err=as_json),
        )
    line = (
        f"platoon-record {run_id}: {stats['total_messages']} messages on "
        f"{len(stats['messages'])} keys, {stats['total_gaps']} lost (sequence gaps) -> {out}"
    )
    emit(stats, line, as_json=as_json)
