"""``platoon certs DIR``: generate the credentials that ``--secure DIR`` reads."""

from __future__ import annotations

from pathlib import Path

import click

from platoon.tools.commands.options import emit, json_option, setup_logging, verbose_option
from platoon.tools.exits import EXIT_BAD_INPUT, exit_on_error

__all__ = ["command"]


@click.command("certs")
@click.argument("directory", type=click.Path(path_type=Path))
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path), required=False)
@click.option(
    "--robot", "robots", multiple=True, help="A robot id (repeatable; adds to SCENARIO's)."
)
@click.option(
    "--host",
    "hosts",
    multiple=True,
    help="A DNS name or IP address the world is reached at, besides loopback (repeatable).",
)
@click.option(
    "--days",
    type=int,
    default=None,
    help="Validity of the certificates in days [default: 365].",
)
@click.option("--force", is_flag=True, help="Overwrite the files of a non-empty DIRECTORY.")
@json_option
@verbose_option
def command(
    directory: Path,
    scenario: Path | None,
    robots: tuple[str, ...],
    hosts: tuple[str, ...],
    days: int | None,
    force: bool,
    as_json: bool,
    verbose: bool,
) -> None:
    """Write a test CA and an identity for the world, each robot, the recorder and the operator.

    The robots are SCENARIO's, plus any --robot. Copy DIRECTORY/ca.pem and
    DIRECTORY/<robot>/ to each robot's machine; keep DIRECTORY/ca-key.pem elsewhere.

    \b
    Example:
      platoon certs secrets/ scenarios/paper-5.2-formation-case2-printed.toml
      platoon run scenarios/paper-5.2-formation-case2-printed.toml --secure secrets/
    """
    from platoon.tools.bus.certs import DEFAULT_DAYS, generate

    setup_logging(verbose)

    # A path the user named that cannot be written is bad input, not a failed run.
    with exit_on_error("certs: ", os_status=EXIT_BAD_INPUT):
        ids = list(robots)
        if scenario is not None:
            from platoon.protocol.scenario import load_scenario

            ids = [r.id for r in load_scenario(scenario).robots] + ids
        result = generate(
            directory, ids, hosts=hosts, days=DEFAULT_DAYS if days is None else days, force=force
        )
    names = ", ".join(result.identities)
    data = {
        "directory": str(directory),
        "identities": list(result.identities),
        "hosts": list(result.hosts),
        "not_after": result.not_after.isoformat(),
    }
    line = (
        f"platoon-certs: {directory}: CA and identities {names}; world reachable as "
        f"{', '.join(result.hosts)}; valid until {result.not_after:%Y-%m-%d}"
    )
    emit(data, line, as_json=as_json)
