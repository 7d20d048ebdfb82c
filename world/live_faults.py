"""Live faults: a ``fault_ctl`` request (``platoon fault``) applied to a running world's links.

Kept apart from the world process's bus code: this is the rule of what a request may do,
checked and applied at a tick boundary; the process only receives the query and replies
(docs/faults.md, "Live faults").
"""

from __future__ import annotations

from collections.abc import Container

import msgspec

from platoon.protocol.errors import ScenarioError
from platoon.protocol.faults import LINKS, fault_span_ticks
from platoon.protocol.scenario import parse_fault
from platoon.protocol.wire import ProtocolError, decode_fault_ctl
from platoon.world.channel import Channel

__all__ = ["apply_request"]


def apply_request(
    payload: bytes | None,
    *,
    run: str,
    k: int,
    dt: float,
    robots: Container[str],
    channel: Channel,
) -> tuple[bool, str]:
    """Validate a live-fault request and apply it to ``channel`` at tick ``k``.

    Parameters
    ----------
    payload : bytes or None
        The query's payload (a ``fault_ctl`` message).
    run : str
        The world's run id (the request must carry it).
    k : int
        The tick boundary at which the request takes effect.
    dt : float
        Tick length, s (a fault window shorter than one tick is refused).
    robots : container of str
        The world's robot ids.
    channel : Channel
        The links the fault acts on.

    Returns
    -------
    (bool, str)
        Whether it was applied, and what was done or why it was refused (one line).
    """
    try:
        if payload is None:
            raise ProtocolError("no payload")
        req = decode_fault_ctl(payload, run=run)
        if req.op == "add":
            spec = parse_fault(req.spec or {}, "fault")
            if spec.kind in ("kill", "freeze"):
                raise ScenarioError(
                    "fault: live faults act on links; kill and freeze are scheduled"
                )
            if spec.robot != "*" and spec.robot not in robots:
                raise ScenarioError(f"fault: robot: '{spec.robot}' names no robot")
            first, end = fault_span_ticks(spec, dt)
            if end is not None and end <= first:
                raise ScenarioError(
                    f"fault: the window [{spec.start!r}, {spec.end!r}) s is shorter than "
                    f"one tick (dt = {dt!r})"
                )
            links = channel.add_live(spec, k)
            return True, f"{spec.kind} on {', '.join(links)} from tick {k}"
        if req.robot == "*":
            req = msgspec.structs.replace(req, robot=None)
        if req.robot is not None and req.robot not in robots:
            raise ScenarioError(f"fault: robot: '{req.robot}' names no robot")
        if req.link is not None and req.link not in LINKS:
            raise ScenarioError(f"fault: link: must be one of {', '.join(LINKS)}")
        n = channel.clear(k, req.robot, req.link)
        return True, f"cleared {n} active fault(s) at tick {k}"
    except (ProtocolError, ScenarioError) as exc:
        return False, str(exc)
