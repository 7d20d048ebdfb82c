"""Live faults: ask a running world to inject or clear a link fault (``platoon fault``).

The request goes to the world's ``control/fault`` queryable (:mod:`platoon.protocol.keys`); the
world applies it at the next tick boundary, records it as an event, and replies with the
tick it took effect. Its ``start`` and ``end`` are relative to that tick, in sim seconds.
"""

from __future__ import annotations

from typing import Any

from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import RunKeys

__all__ = ["FAULT_OPTION_FIELDS", "FaultRequestError", "request_fault"]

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


def request_fault(
    conf: Any, run: str, op: str, spec: dict[str, Any] | None, robot: str | None, link: str | None
) -> str:
    """Send one live-fault request to run ``run``'s world and return its reply.

    Raises
    ------
    platoon.protocol.discovery.NoWorld
        No world of that run answered within :data:`REPLY_TIMEOUT_S`.
    FaultRequestError
        The world rejected the request (the message says why).
    """
    import zenoh

    from platoon.protocol.discovery import NoWorld
    from platoon.protocol.wire import FaultCtlMsg, ProtocolError, decode_event, encode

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
