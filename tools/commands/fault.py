"""``platoon fault --run ID ...``: inject or clear a link fault on a running world."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from platoon.protocol.faults import LINK_KINDS, LINKS
from platoon.protocol.keys import check_run_id
from platoon.protocol.scenario import parse_fault
from platoon.tools.bus.endpoints import default_endpoint
from platoon.tools.commands.options import (
    connect_option,
    emit,
    json_option,
    secure_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import EXIT_BAD_INPUT, exit_on_error, fail

__all__ = ["command"]


@click.command("fault")
@click.option("--run", "run_id", required=True, help="Run id of the running world.")
@connect_option
@secure_option
@click.option("--robot", default=None, help="Robot id, or '*' for every robot.")
@click.option("--link", type=click.Choice(LINKS), default=None, help="Which direction.")
@click.option("--kind", type=click.Choice(LINK_KINDS), default=None, help="The fault kind.")
@click.option("--p", "p", type=float, default=None, help="Probability (drop, burst, ...).")
@click.option("--r", "r", type=float, default=None, help="burst: bad -> good probability.")
@click.option("--one-minus-h", type=float, default=None, help="burst: loss in the bad state.")
@click.option("--one-minus-k", type=float, default=None, help="burst: loss in the good state.")
@click.option("--delay", type=float, default=None, help="delay: fixed latency, s.")
@click.option("--jitter", type=float, default=None, help="delay: jitter, s.")
@click.option("--distribution", type=click.Choice(["uniform", "normal"]), default=None)
@click.option("--lag", type=float, default=None, help="reorder: hold-back, s.")
@click.option("--mode", type=click.Choice(["nan", "bias"]), default=None, help="corrupt mode.")
@click.option("--field", "field_name", default=None, help="corrupt: the field hit.")
@click.option("--bias", type=float, default=None, help="corrupt: the bias added.")
@click.option("--after", type=float, default=None, help="Start this many sim s from now [0].")
@click.option("--for", "duration", type=float, default=None, help="Sim seconds it lasts.")
@click.option("--clear", is_flag=True, help="End every fault on the selected links now.")
@json_option
@verbose_option
def command(
    run_id: str,
    connect: tuple[str, ...],
    secure: Path | None,
    robot: str | None,
    link: str | None,
    kind: str | None,
    after: float | None,
    duration: float | None,
    clear: bool,
    as_json: bool,
    verbose: bool,
    **params: Any,
) -> None:
    """Inject a link fault into run --run's world, live, or --clear faults.

    \b
    Examples:
      platoon fault --run demo --robot f1 --link cmd --kind drop --p 0.3 --for 10
      platoon fault --run demo --robot '*' --link meas --kind delay --delay 0.05
      platoon fault --run demo --clear
    """
    from platoon.tools.bus.config import client_config
    from platoon.tools.bus.live_faults import (
        FAULT_OPTION_FIELDS,
        FaultRequestError,
        request_fault,
    )
    from platoon.tools.bus.security import OPERATOR

    setup_logging(verbose)
    given = {name: v for name, v in params.items() if v is not None}
    with exit_on_error():  # a bad fault's message names its field ("fault: robot: ...")
        check_run_id(run_id)
        if clear:
            if kind is not None or given or duration is not None or after is not None:
                raise click.UsageError("fault: --clear takes only --robot and --link")
            op, spec = "clear", None
        else:
            if kind is None or link is None or robot is None:
                raise click.UsageError(
                    "fault: a fault needs --robot, --link and --kind (or --clear)"
                )
            start = after or 0.0
            spec = {"link": link, "robot": robot, "kind": kind, "start": start}
            if duration is not None:
                spec["end"] = start + duration
            spec.update({FAULT_OPTION_FIELDS[name]: v for name, v in given.items()})
            parse_fault(spec, "fault")  # the same validation as a [[fault]] table
            op = "add"
    with exit_on_error("fault: "):
        conf = client_config(
            list(connect) or [default_endpoint(secure)], secure=secure, identity=OPERATOR
        )
        try:
            detail = request_fault(
                conf, run_id, op, spec, robot if clear else None, link if clear else None
            )
        except FaultRequestError as exc:
            fail(f"fault: the world refused: {exc}", EXIT_BAD_INPUT)
    line = f"platoon-fault {run_id}: {detail}"
    emit({"run": run_id, "op": op, "detail": detail}, line, as_json=as_json)
