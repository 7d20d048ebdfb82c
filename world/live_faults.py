"""Live faults: a ``fault_ctl`` request (``platoon fault``) applied to a running world's links.

Kept apart from the world process's bus code: this is the rule of what a request may do,
checked and applied at a tick boundary; the process only receives the query and replies
(docs/faults.md, "Live faults"). The ops are ``add`` (a fault, named by its spec's
``name`` or a generated one), ``clear`` (every fault on some links), ``remove`` (one fault,
by name) and ``list`` (what the world has, one JSON object per fault).
"""

from __future__ import annotations

import json
import re
from collections.abc import Container
from dataclasses import dataclass
from typing import Any

import msgspec

from platoon.protocol.errors import ScenarioError
from platoon.protocol.faults import FAULT_NAME_PATTERN, LINKS, fault_span_ticks
from platoon.protocol.scenario import parse_fault
from platoon.protocol.wire import MAX_DETAIL_CHARS, ProtocolError, decode_fault_ctl
from platoon.world.channel import Channel

__all__ = ["Outcome", "apply_request", "listing_json"]


@dataclass(frozen=True, slots=True)
class Outcome:
    """What a request did: the reply's kind and detail, and for ``list`` the faults.

    Attributes
    ----------
    ok : bool
        Whether it was applied (reply kind ``ok``) or refused (``error``).
    detail : str
        What was done, or why it was refused (one line).
    faults : tuple of str
        ``list``: one JSON object per fault (each its own ``fault`` reply).
    record : bool
        Whether the world records it as an event: a ``list`` changes nothing, so only a
        refused one is recorded.
    """

    ok: bool
    detail: str
    faults: tuple[str, ...] = ()
    record: bool = True


def listing_json(entry: dict[str, Any]) -> str:
    """One fault of a listing as compact JSON, within an event's ``detail`` limit.

    A ``robot = "*"`` fault on very many robots lists its links as ``<dir>/*``.
    """
    text = json.dumps(entry, allow_nan=False, separators=(",", ":"))
    if len(text) > MAX_DETAIL_CHARS:
        links = sorted({f"{link.split('/')[0]}/*" for link in entry["links"]})
        text = json.dumps({**entry, "links": links}, allow_nan=False, separators=(",", ":"))
    return text


def apply_request(
    payload: bytes | None,
    *,
    run: str,
    k: int,
    dt: float,
    robots: Container[str],
    channel: Channel,
) -> Outcome:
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
    Outcome
        Whether it was applied, and what was done or why it was refused (one line).
    """
    try:
        if payload is None:
            raise ProtocolError("no payload")
        req = decode_fault_ctl(payload, run=run)
        if req.name is not None and req.op != "remove":
            raise ScenarioError(
                f"fault: name: only with op remove (an add names its fault in spec.name), "
                f"got op {req.op}"
            )
        if req.op in ("list", "remove") and (
            req.spec is not None or req.robot is not None or req.link is not None
        ):
            raise ScenarioError(f"fault: {req.op} takes no spec, robot or link")
        if req.op == "list":
            faults = tuple(listing_json(entry) for entry in channel.listing(k))
            return Outcome(True, f"{len(faults)} fault(s) at tick {k}", faults, record=False)
        if req.op == "remove":
            return _remove(channel, k, req.name or "")
        if req.op == "add":
            return _add(req.spec or {}, k=k, dt=dt, robots=robots, channel=channel)
        if req.robot == "*":
            req = msgspec.structs.replace(req, robot=None)
        if req.robot is not None and req.robot not in robots:
            raise ScenarioError(f"fault: robot: '{req.robot}' names no robot")
        if req.link is not None and req.link not in LINKS:
            raise ScenarioError(f"fault: link: must be one of {', '.join(LINKS)}")
        n = channel.clear(k, req.robot, req.link)
        return Outcome(True, f"cleared {n} active fault(s) at tick {k}")
    except (ProtocolError, ScenarioError) as exc:
        return Outcome(False, str(exc))


def _add(
    data: dict[str, Any], *, k: int, dt: float, robots: Container[str], channel: Channel
) -> Outcome:
    spec = parse_fault(data, "fault")
    if spec.kind in ("kill", "freeze"):
        raise ScenarioError("fault: live faults act on links; kill and freeze are scheduled")
    if spec.robot != "*" and spec.robot not in robots:
        raise ScenarioError(f"fault: robot: '{spec.robot}' names no robot")
    first, end = fault_span_ticks(spec, dt)
    if end is not None and end <= first:
        raise ScenarioError(
            f"fault: the window [{spec.start!r}, {spec.end!r}) s is shorter than "
            f"one tick (dt = {dt!r})"
        )
    if spec.name is not None and spec.name in channel.named:
        raise ScenarioError(
            f"fault: name: '{spec.name}' is taken (a name means one fault in a run)"
        )
    name = spec.name or channel.live_name(spec)
    links = channel.add_live(spec, k, name)
    return Outcome(True, f"{name}: {spec.kind} on {_links_text(list(links))} from tick {k}")


def _links_text(links: list[str]) -> str:
    """The links a fault acts on, short enough for an event's detail at any platoon size."""
    if len(links) <= _LINKS_SHOWN:
        return ", ".join(links)
    return f"{len(links)} links ({', '.join(links[:_LINKS_SHOWN])}, ...)"


#: Links named in a reply before the rest are only counted.
_LINKS_SHOWN = 4


def _remove(channel: Channel, k: int, name: str) -> Outcome:
    if not re.fullmatch(FAULT_NAME_PATTERN, name):
        raise ScenarioError(f"fault: name: must match {FAULT_NAME_PATTERN}, got {name[:80]!r}")
    try:
        fault, ended = channel.remove(k, name)
    except KeyError:
        raise ScenarioError(f"fault: name: no fault named '{name}' in this run") from None
    links = _links_text([lk.name for lk, _ in fault.parts])
    return Outcome(
        True,
        f"removed {name}: {fault.spec.kind} on {links} at tick {k} "
        f"({ended} active window(s) ended)",
    )
