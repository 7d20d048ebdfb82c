"""Live faults: ask a running world to add, list, remove or clear link faults (``platoon fault``).

The request goes to the world's ``control/fault`` queryable (:mod:`platoon.protocol.keys`); the
world applies it at the next tick boundary, records it as an event (a ``list`` changes
nothing and is not recorded), and replies with the tick it took effect. An added fault's
``start`` and ``end`` are relative to that tick, in sim seconds.
"""

from __future__ import annotations

import json
from typing import Any

from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import RunKeys

__all__ = [
    "FAULT_OPTION_FIELDS",
    "FaultRequestError",
    "list_faults",
    "request_fault",
    "request_payload",
]

#: Wall seconds to wait for the world's reply.
REPLY_TIMEOUT_S = 10.0

#: CLI option → fault field, for the parameters of every link fault kind.
FAULT_OPTION_FIELDS: dict[str, str] = {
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


def request_payload(run: str, op: str, **fields: Any) -> bytes:
    """The encoded ``fault_ctl`` request of ``op`` (``spec``, ``robot``, ``link``, ``name``)."""
    from platoon.protocol.wire import FaultCtlMsg, encode

    return encode(
        FaultCtlMsg(
            run=run,
            seq=0,
            k=0,
            op=op,
            spec=fields.get("spec"),
            robot=fields.get("robot"),
            link=fields.get("link"),
            name=fields.get("name"),
        )
    )


def _ask(conf: Any, run: str, op: str, **fields: Any) -> list[Any]:
    """Send one ``fault_ctl`` request; the world's replies in the order it sent them.

    Raises
    ------
    platoon.protocol.discovery.NoWorld
        No world of that run answered within :data:`REPLY_TIMEOUT_S`.
    FaultRequestError
        The world rejected the request (the message says why), or replied badly.
    """
    import zenoh

    from platoon.protocol.discovery import NoWorld
    from platoon.protocol.wire import ProtocolError, decode_event

    keys = RunKeys(run)
    payload = request_payload(run, op, **fields)
    with zenoh.open(conf) as session:
        # A list has several replies on the one key: consolidation would keep only one.
        replies = list(
            session.get(
                keys.control_fault,
                payload=payload,
                timeout=REPLY_TIMEOUT_S,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
        )
    events = []
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            events.append(decode_event(reply.ok.payload.to_bytes(), run=run))
        except ProtocolError as exc:
            raise FaultRequestError(f"the world sent a bad reply: {exc}") from None
    if not events:
        raise NoWorld(f"no world of run {run!r} answered (is it running, and is the run id right?)")
    events.sort(key=lambda ev: ev.seq)
    head = next((ev for ev in events if ev.kind in ("ok", "error")), None)
    if head is None:
        raise FaultRequestError("the world sent a bad reply: no ok or error")
    if head.kind == "error":
        raise FaultRequestError(head.detail)
    return events


def request_fault(
    conf: Any,
    run: str,
    op: str,
    spec: dict[str, Any] | None,
    robot: str | None,
    link: str | None,
    name: str | None = None,
) -> str:
    """Send one live-fault request (``add``, ``clear`` or ``remove``) and return its reply.

    An ``add``'s detail starts with the fault's name: ``<name>: <kind> on <links> from tick
    <k>``; ``name`` is for ``remove`` (an ``add`` names its fault in ``spec["name"]``).

    Raises
    ------
    platoon.protocol.discovery.NoWorld
        No world of that run answered within :data:`REPLY_TIMEOUT_S`.
    FaultRequestError
        The world rejected the request (the message says why).
    """
    events = _ask(conf, run, op, spec=spec, robot=robot, link=link, name=name)
    return next(ev.detail for ev in events if ev.kind == "ok")


def list_faults(conf: Any, run: str) -> tuple[int, list[dict[str, Any]]]:
    """The faults run ``run``'s world has: ``(tick, faults)``, each fault a JSON object.

    Raises
    ------
    platoon.protocol.discovery.NoWorld
        No world of that run answered within :data:`REPLY_TIMEOUT_S`.
    FaultRequestError
        The world refused, or its replies are incomplete or not JSON.
    """
    events = _ask(conf, run, "list")
    head = next(ev for ev in events if ev.kind == "ok")
    items = [ev for ev in events if ev.kind == "fault"]
    count = head.detail.split(" ", 1)[0]
    if not count.isdigit() or int(count) != len(items):
        raise FaultRequestError(
            f"the world's list is incomplete: {len(items)} fault(s) of {head.detail!r}"
        )
    try:
        faults = [json.loads(ev.detail) for ev in items]
    except json.JSONDecodeError as exc:
        raise FaultRequestError(f"the world sent a bad fault entry: {exc}") from None
    return head.k, faults
