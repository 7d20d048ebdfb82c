"""``platoon fault``: inject or clear a link fault on a running world.

The request goes to the world's ``control/fault`` queryable (:mod:`protocol.keys`); the
world applies it at the next tick boundary, records it as an event, and replies with the
tick it took effect. Its ``start`` and ``end`` are relative to that tick, in sim seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from protocol.errors import PlatoonError
from protocol.faults import LINK_KINDS, LINKS, parse_fault
from protocol.keys import RunKeys, check_run_id
from tools.options import connect_option, default_endpoint, secure_option

__all__ = ["command", "request_fault"]

#: Wall seconds to wait for the world's reply.
REPLY_TIMEOUT_S = 10.0

#: CLI option → fault field, for the parameters of every link fault kind.
_PARAMS = {
    "p": "p",
    "r": "r",
    "one_minus_h": "one_minus_h",
    "one_minus_k": "one_minus_k",
    "delay": "delay",
    "jitter": "jitter",
    "distribution": "distribution",
    "lag": "lag",
    "mode": "mode",
    "field_name": "field",
    "bias": "bias",
}


class FaultRequestError(PlatoonError, RuntimeError):
    """The world refused a live fault; the message is its reason."""


def request_fault(
    conf: Any, run: str, op: str, spec: dict[str, Any] | None, robot: str | None, link: str | None
) -> str:
    """Send one live-fault request to run ``run``'s world and return its reply.

    Raises
    ------
    protocol.discovery.NoWorld
        No world of that run answered within :data:`REPLY_TIMEOUT_S`.
    FaultRequestError
        The world rejected the request (the message says why).
    """
    import zenoh

    from protocol.discovery import NoWorld
    from protocol.wire import FaultCtlMsg, ProtocolError, decode_event, encode

    keys = RunKeys(run)
    payload = encode(FaultCtlMsg(run=run, seq=0, k=0, op=op, spec=spec, robot=robot, link=link))
    with zenoh.open(conf) as session:
        replies = list(session.get(keys.control_fault, payload=payload, timeout=REPLY_TIMEOUT_S))
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            ev = decode_event(reply.ok.payload.to_bytes(), run=run)
        except ProtocolError as exc:
            raise FaultRequestError(f"the world sent a bad reply: {exc}") from None
        if ev.kind != "ok":
            raise FaultRequestError(ev.detail)
        return ev.detail
    raise NoWorld(f"no world of run {run!r} answered (is it running, and is the run id right?)")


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
    **params: Any,
) -> None:
    """Inject a link fault into run --run's world, live, or --clear faults.

    \b
    Examples:
      platoon fault --run demo --robot f1 --link cmd --kind drop --p 0.3 --for 10
      platoon fault --run demo --robot '*' --link meas --kind delay --delay 0.05
      platoon fault --run demo --clear
    """
    from tools import cli as _cli
    from tools.security import OPERATOR
    from tools.zconfig import client_config

    given = {name: v for name, v in params.items() if v is not None}
    try:
        check_run_id(run_id)
        if clear:
            if kind is not None or given or duration is not None or after is not None:
                raise click.UsageError("--clear takes only --robot and --link")
            op, spec = "clear", None
        else:
            if kind is None or link is None or robot is None:
                raise click.UsageError("a fault needs --robot, --link and --kind (or --clear)")
            start = after or 0.0
            spec = {"link": link, "robot": robot, "kind": kind, "start": start}
            if duration is not None:
                spec["end"] = start + duration
            spec.update({_PARAMS[name]: v for name, v in given.items()})
            parse_fault(spec, "fault")  # the same validation as a [[fault]] table
            op = "add"
    except click.UsageError as exc:
        _cli._fail(f"fault: {exc.message}", _cli.EXIT_BAD_INPUT)
    except PlatoonError as exc:
        _cli._fail(str(exc), _cli.EXIT_BAD_INPUT)
    with _cli.bus_process_errors("fault: "):
        conf = client_config(
            list(connect) or [default_endpoint(secure)], secure=secure, identity=OPERATOR
        )
        try:
            detail = request_fault(
                conf, run_id, op, spec, robot if clear else None, link if clear else None
            )
        except FaultRequestError as exc:
            _cli._fail(f"fault: the world refused: {exc}", _cli.EXIT_BAD_INPUT)
    click.echo(f"platoon-fault {run_id}: {detail}")
