"""The channel model: every robot's simulated radio link, in both directions.

The world is the network simulator (as ns-3 or Gazebo's comms models are): each robot
has a link ``meas/<robot>`` (world → agent) and ``cmd/<robot>`` (agent → world), and the
faults of the scenario (:mod:`platoon.protocol.faults`) act on the messages sent over them.
Time is the tick: a message sent at tick ``k`` with latency ``L`` arrives at tick
``k + ⌈L/dt⌉``, in lockstep and realtime alike.

Determinism
-----------
Every fault on every link draws from its own stream
``link/<dir>/<robot>/<kind>/<n>`` (``live/<m>/…`` for a live fault), and every active
fault draws the same count of numbers for every message sent while it is active, whether
or not another fault already lost the message. So the draws of a fault depend only on
the seed, its own link and the sequence of messages on that link: adding a fault on one
link changes nothing on any other link, nor any sensor stream; and raising a drop
probability in a sweep drops a superset of the messages (common random numbers).

Receivers
---------
A receiver reads at most one message per tick, the newest to arrive; older ones that
arrive in the same tick are *superseded*. A message no newer than the last one accepted
(a duplicate, or one a reordering overtook) is *stale* and discarded, as a frame counter
would. Both directions follow this rule; :meth:`Channel.deliver` and
:meth:`Channel.effective` implement it.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from platoon.protocol.faults import (
    ALL_ROBOTS,
    WHERE_AND_WHEN,
    BlackoutFault,
    BurstFault,
    CorruptFault,
    DelayFault,
    DropFault,
    DuplicateFault,
    LinkFault,
    ReorderFault,
    live_fault_name,
    scheduled_fault_name,
    tick_of,
    ticks_of,
)
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.wire import CmdMsg, MeasMsg, ProtocolError, decode_cmd, decode_meas, encode
from platoon.world.rng import named_stream

__all__ = [
    "ACTIONS",
    "FAULT_ACTIONS",
    "Channel",
    "Delivery",
    "Effective",
    "FaultEvent",
    "Link",
    "NamedFault",
    "corrupt_command",
    "corrupt_measurement",
]

#: What the channel counts, per link (``docs/faults.md``).
ACTIONS: tuple[str, ...] = (
    "sent",
    "dropped",
    "delayed",
    "duplicated",
    "reordered",
    "corrupted",
    "delivered",
    "rejected",
    "superseded",
    "stale",
    "window_start",
    "window_end",
)

#: The actions a fault takes on a message (the others count traffic and its fate).
FAULT_ACTIONS: frozenset[str] = frozenset(
    {"dropped", "delayed", "duplicated", "reordered", "corrupted"}
)

#: Run id used to round-trip a corrupted payload through the wire validation.
_RUN = "channel"

#: Order in which a message meets the faults of its link.
_STAGES: tuple[type, ...] = (
    BlackoutFault,
    DropFault,
    BurstFault,
    CorruptFault,
    DelayFault,
    ReorderFault,
    DuplicateFault,
)


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """One applied fault: what happened to which message, on which link, at which tick.

    Attributes
    ----------
    k : int
        Tick at which it happened (a message's send tick; a window's first or end tick).
    link : str
        ``meas/<robot>`` or ``cmd/<robot>``.
    fault : str
        The fault kind that acted (``drop``, ``delay`` …), or ``receiver``.
    action : str
        One of :data:`ACTIONS`.
    msg_k : int or None
        Tick of the message concerned (the measurement it is, or answers).
    detail : str
        Human-readable specifics (the delay in ticks, the field corrupted …).
    """

    k: int
    link: str
    fault: str
    action: str
    msg_k: int | None = None
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Item:
    """A message in flight: the record, and what the channel did to it."""

    msg_k: int
    payload: Measurement | Command
    corrupted: str | None = None  # "nan" or "bias"
    copy: bool = False


@dataclass(frozen=True, slots=True)
class Effective:
    """What a robot's command link gives at one tick (:meth:`Channel.take_command`).

    ``cmd`` is the command that takes effect (None if none does), ``msg_k`` the tick of the
    measurement it answers, ``tainted`` whether it derives from a biased payload, and
    ``rejected`` whether a corrupted command failed validation instead.
    """

    cmd: Command | None
    msg_k: int = -1
    tainted: bool = False
    rejected: bool = False


@dataclass(frozen=True, slots=True)
class Delivery:
    """What a receiver gets at one tick.

    ``newest`` is the message it reads (None when nothing new arrived); ``fresh`` says
    whether it is newer than the last one accepted; ``extra`` are the duplicates and
    overtaken messages that arrived too, which the receiver must discard.
    """

    newest: Item | None
    fresh: bool
    extra: tuple[Item, ...] = ()


_NOTHING = Delivery(None, False)
_NO_COMMAND = Effective(None)
_REJECTED = Effective(None, rejected=True)


def corrupt_measurement(m: Measurement, fault: CorruptFault) -> Measurement:
    """``m`` with ``fault.field`` replaced by NaN or biased by ``fault.bias``."""

    def hit(x: float) -> float:
        return math.nan if fault.mode == "nan" else x + fault.bias

    name = fault.field
    if name.startswith("pos."):
        i = 0 if name.endswith("x") else 1
        pos = list(m.pos)
        pos[i] = hit(pos[i])
        return msgspec.structs.replace(m, pos=(pos[0], pos[1]))
    if name.startswith("vel."):
        i = 0 if name.endswith("x") else 1
        vel = list(m.vel)
        vel[i] = hit(vel[i])
        return msgspec.structs.replace(m, vel=(vel[0], vel[1]))
    return msgspec.structs.replace(m, **{name: hit(getattr(m, name))})


def corrupt_command(c: Command, fault: CorruptFault) -> Command:
    """``c`` with ``fault.field`` (``a`` or ``omega``) replaced by NaN or biased."""
    value = getattr(c, fault.field)
    new = math.nan if fault.mode == "nan" else value + fault.bias
    return msgspec.structs.replace(c, **{fault.field: new})


class _Active:
    """One fault on one link: its window in ticks, its stream, its state."""

    def __init__(self, spec: LinkFault, stream: str, seed: int, dt: float, origin: int) -> None:
        self.spec = spec
        self.stream = stream
        self.rng = named_stream(seed, stream)
        self.first = origin + tick_of(spec.start, dt)
        self.end = None if spec.end is None else origin + tick_of(spec.end, dt)
        self.dt = dt
        self.bad = False  # Gilbert-Elliott state
        self.opened = self.closed = False  # window_start / window_end emitted
        if isinstance(spec, ReorderFault):
            self.lag_ticks = max(1, ticks_of(spec.lag, dt))

    def active(self, k: int) -> bool:
        return k >= self.first and (self.end is None or k < self.end)

    def delay_ticks(self) -> int:
        spec: DelayFault = self.spec  # type: ignore[assignment]
        if spec.jitter == 0.0:
            latency = spec.delay
        elif spec.distribution == "uniform":
            latency = spec.delay + spec.jitter * (2.0 * self.rng.random() - 1.0)
        else:
            latency = spec.delay + spec.jitter * self.rng.standard_normal()
        return ticks_of(max(0.0, latency), self.dt)

    def burst_lost(self) -> bool:
        """netem's ``loss_gilb_ell``: transition first, then loss by the prior state."""
        spec: BurstFault = self.spec  # type: ignore[assignment]
        u_transition, u_loss = self.rng.random(2)
        if not self.bad:
            if u_transition < spec.p:
                self.bad = True
            return bool(u_loss < spec.one_minus_k)
        if u_transition < spec.r:
            self.bad = False
        return bool(u_loss < spec.one_minus_h)


@dataclass
class NamedFault:
    """One fault of the run by its name: its spec and its copies on the links it acts on.

    A ``robot = "*"`` fault has one copy per robot. ``removed`` faults keep their name, so
    a name means one fault for the whole run (a log is unambiguous).
    """

    name: str
    spec: LinkFault
    origin: str  # "scheduled" or "live"
    parts: list[tuple[Link, _Active]] = field(default_factory=list)
    removed: bool = False

    def describe(self, k: int) -> dict[str, Any]:
        """What ``platoon fault --list`` shows of it at tick boundary ``k`` (JSON data)."""
        ends = [f.end for _, f in self.parts]
        states = [
            "active" if f.active(k) else "pending" if f.first > k and not f.closed else "ended"
            for _, f in self.parts
        ]
        state = next((s for s in ("active", "pending") if s in states), "ended")
        return {
            "name": self.name,
            "kind": self.spec.kind,
            "origin": self.origin,
            "links": [lk.name for lk, _ in self.parts],
            "params": self.spec.model_dump(exclude=set(WHERE_AND_WHEN)),
            "start_tick": min(f.first for _, f in self.parts),
            "end_tick": None if None in ends else max(e for e in ends if e is not None),
            "state": state,
            "active": state == "active",
        }


class Link:
    """One direction of one robot's link: its faults and the messages in flight."""

    def __init__(self, direction: str, robot: str) -> None:
        self.direction = direction
        self.robot = robot
        self.name = f"{direction}/{robot}"
        self.faults: list[_Active] = []
        self.inflight: dict[int, list[Item]] = {}
        self.last_k = -1  # newest message the receiver accepted
        self.counts: Counter[str] = Counter()

    def send(self, k: int, item: Item, emit: Callable[[FaultEvent], None]) -> None:
        """Pass a message sent at tick ``k`` through the link's active faults."""
        self.counts["sent"] += 1
        active = [f for f in self.faults if f.active(k)] if self.faults else None
        if not active:
            self.inflight.setdefault(k, []).append(item)
            return
        lost_by: str | None = None
        corrupt: CorruptFault | None = None
        delay = 0
        reorder = 0
        copies = 0
        # Every active fault draws its numbers, lost message or not (module docstring).
        for f in sorted(active, key=lambda f: _STAGES.index(type(f.spec))):
            spec = f.spec
            if isinstance(spec, BlackoutFault):
                lost_by = lost_by or "blackout"
            elif isinstance(spec, DropFault):
                if f.rng.random() < spec.p:
                    lost_by = lost_by or "drop"
            elif isinstance(spec, BurstFault):
                if f.burst_lost():
                    lost_by = lost_by or "burst"
            elif isinstance(spec, CorruptFault):
                if f.rng.random() < spec.p and corrupt is None:
                    corrupt = spec
            elif isinstance(spec, DelayFault):
                delay += f.delay_ticks()
            elif isinstance(spec, ReorderFault):
                if f.rng.random() < spec.p:
                    reorder += f.lag_ticks
            elif isinstance(spec, DuplicateFault) and f.rng.random() < spec.p:
                copies += 1
        if lost_by is not None:
            self._count(emit, FaultEvent(k, self.name, lost_by, "dropped", item.msg_k))
            return
        if corrupt is not None:
            payload = item.payload
            if isinstance(payload, Measurement):
                payload = corrupt_measurement(payload, corrupt)
            else:
                payload = corrupt_command(payload, corrupt)
            item = Item(item.msg_k, payload, corrupted=corrupt.mode)
            detail = f"{corrupt.field} {'NaN' if corrupt.mode == 'nan' else f'+{corrupt.bias:g}'}"
            self._count(emit, FaultEvent(k, self.name, "corrupt", "corrupted", item.msg_k, detail))
        if delay:
            self._count(
                emit, FaultEvent(k, self.name, "delay", "delayed", item.msg_k, f"{delay} ticks")
            )
        if reorder:
            self._count(
                emit,
                FaultEvent(k, self.name, "reorder", "reordered", item.msg_k, f"+{reorder} ticks"),
            )
        arrival = k + delay + reorder
        slot = self.inflight.setdefault(arrival, [])
        slot.append(item)
        for _ in range(copies):
            slot.append(dataclasses.replace(item, copy=True))
            self._count(emit, FaultEvent(k, self.name, "duplicate", "duplicated", item.msg_k))

    def receive(self, k: int, emit: Callable[[FaultEvent], None]) -> Delivery:
        """What arrives at tick ``k``, by the receiver rule of the module docstring."""
        items = self.inflight.pop(k, None)
        if not items:
            return _NOTHING
        if len(items) == 1 and items[0].msg_k > self.last_k:
            return Delivery(items[0], True)  # the common case: one message, on time
        newest = max(items, key=lambda it: it.msg_k)  # the first of equal ticks
        fresh = newest.msg_k > self.last_k
        extra: list[Item] = []
        for it in items:
            if it is newest:
                continue
            if it.msg_k <= self.last_k or (it.msg_k == newest.msg_k and fresh):
                extra.append(it)
                self._count(emit, FaultEvent(k, self.name, "receiver", "stale", it.msg_k))
            else:
                self._count(emit, FaultEvent(k, self.name, "receiver", "superseded", it.msg_k))
        if not fresh:
            extra.insert(0, newest)
            self._count(emit, FaultEvent(k, self.name, "receiver", "stale", newest.msg_k))
            return Delivery(None, False, tuple(extra))
        return Delivery(newest, True, tuple(extra))

    def accept(self, msg_k: int) -> None:
        """The receiver accepted the message of tick ``msg_k``."""
        self.counts["delivered"] += 1
        self.last_k = msg_k

    def reject(self, k: int, item: Item, reason: str, emit: Callable[[FaultEvent], None]) -> None:
        """The receiver's validation rejected ``item`` (a corrupted payload)."""
        self._count(emit, FaultEvent(k, self.name, "receiver", "rejected", item.msg_k, reason))

    def _count(self, emit: Callable[[FaultEvent], None], ev: FaultEvent) -> None:
        self.counts[ev.action] += 1
        emit(ev)


@dataclass
class Channel:
    """Every link of a run, and the faults acting on them.

    Parameters
    ----------
    robots : iterable of str
        Robot ids.
    seed : int
        The scenario seed; every fault stream derives from it.
    dt : float
        Tick length, s.
    faults : iterable of LinkFault
        The scenario's link faults (process faults are ignored here).
    emit : callable
        Called with every :class:`FaultEvent` (the world publishes them).
    """

    robots: tuple[str, ...]
    seed: int
    dt: float
    emit: Callable[[FaultEvent], None] = field(default=lambda ev: None)
    links: dict[str, Link] = field(init=False)
    live_count: int = field(init=False, default=0)
    #: Every fault by name, in the order installed (scheduled ones first).
    named: dict[str, NamedFault] = field(init=False, default_factory=dict)
    # (robot, tick) of the biased measurements accepted: commands answering them are tainted.
    _biased: set[tuple[str, int]] = field(init=False, default_factory=set)
    # The same links by robot, for the per-message calls (no key to format per message).
    _meas: dict[str, Link] = field(init=False, repr=False)
    _cmd: dict[str, Link] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.links = {f"{d}/{r}": Link(d, r) for r in self.robots for d in ("meas", "cmd")}
        self._meas = {r: self.links[f"meas/{r}"] for r in self.robots}
        self._cmd = {r: self.links[f"cmd/{r}"] for r in self.robots}

    @classmethod
    def for_faults(
        cls,
        robots: Iterable[str],
        seed: int,
        dt: float,
        faults: Iterable[Any],
        emit: Callable[[FaultEvent], None] = lambda ev: None,
    ) -> Channel:
        """A channel with the link faults among ``faults`` installed from tick 0."""
        ch = cls(tuple(robots), seed, dt, emit)
        ordinal: Counter[str] = Counter()
        for index, spec in enumerate(faults):
            if spec.kind in ("kill", "freeze"):
                continue
            name = scheduled_fault_name(spec, index)
            ch.named[name] = NamedFault(name, spec, "scheduled")
            for robot in ch._targets(spec):
                base = f"{spec.link}/{robot}/{spec.kind}"
                ch.install(spec, robot, f"link/{base}/{ordinal[base]}", origin=0, name=name)
                ordinal[base] += 1
        return ch

    def _targets(self, spec: LinkFault) -> tuple[str, ...]:
        return self.robots if spec.robot == ALL_ROBOTS else (spec.robot,)

    def install(
        self, spec: LinkFault, robot: str, stream: str, origin: int, name: str = ""
    ) -> None:
        """Add ``spec`` on ``robot``'s link, its window counted from tick ``origin``.

        ``name``: the :class:`NamedFault` (already in :attr:`named`) this copy belongs to.
        """
        link = self.links[f"{spec.link}/{robot}"]
        active = _Active(spec, stream, self.seed, self.dt, origin)
        link.faults.append(active)
        if name:
            self.named[name].parts.append((link, active))

    def live_name(self, spec: LinkFault) -> str:
        """The name a live fault gets by default: the first free ``<kind>-<link>-<robot>-<n>``."""
        n = self.live_count
        while live_fault_name(spec, n) in self.named:
            n += 1  # a user took it with --name
        return live_fault_name(spec, n)

    def add_live(self, spec: LinkFault, k: int, name: str | None = None) -> list[str]:
        """Install a live fault from tick ``k`` (its start and end are relative to ``k``).

        ``name`` defaults to :meth:`live_name`. Returns the links it acts on.

        Raises
        ------
        ValueError
            ``name`` is taken: a name means one fault for the whole run.
        """
        name = name or self.live_name(spec)
        if name in self.named:
            raise ValueError(f"name: '{name}' is taken (a name means one fault in a run)")
        m = self.live_count
        self.live_count += 1
        self.named[name] = NamedFault(name, spec, "live")
        links = []
        for robot in self._targets(spec):
            stream = f"live/{m}/{spec.link}/{robot}/{spec.kind}"
            self.install(spec, robot, stream, origin=k, name=name)
            links.append(f"{spec.link}/{robot}")
            lk = self.links[f"{spec.link}/{robot}"]
            self._windows(lk, lk.faults[-1], k)  # in realtime this tick has begun already
        return links

    def remove(self, k: int, name: str) -> tuple[NamedFault, int]:
        """End the fault ``name`` at tick ``k`` on every link, and drop it from :meth:`listing`.

        Returns it and on how many links its window had begun (and now ends).

        Raises
        ------
        KeyError
            No fault has that name (or it was removed already).
        """
        fault = self.named.get(name)
        if fault is None or fault.removed:
            raise KeyError(name)
        fault.removed = True
        return fault, sum(self._end(lk, f, k) for lk, f in fault.parts)

    def listing(self, k: int) -> list[dict[str, Any]]:
        """Every fault not removed, as ``platoon fault --list`` shows it at tick ``k``."""
        return [f.describe(k) for f in self.named.values() if not f.removed]

    def clear(self, k: int, robot: str | None = None, link: str | None = None) -> int:
        """End, at tick ``k``, every fault still active on the matching links."""
        ended = 0
        for lk in self.links.values():
            if (robot is not None and lk.robot != robot) or (
                link is not None and lk.direction != link
            ):
                continue
            for f in lk.faults:
                ended += self._end(lk, f, k)
        return ended

    def _end(self, lk: Link, f: _Active, k: int) -> bool:
        """End ``f`` at tick ``k`` if it is active or pending; whether its window had begun."""
        if f.end is not None and f.end <= k:
            return False
        begun = f.opened
        f.first = min(f.first, k)
        f.end = k
        if not f.opened:
            f.closed = True  # it had not started: it never will
        self._windows(lk, f, k)
        return begun

    def begin_tick(self, k: int) -> None:
        """Emit the start and end of every fault window at tick ``k``."""
        for lk in self.links.values():
            for f in lk.faults:
                self._windows(lk, f, k)

    def _windows(self, lk: Link, f: _Active, k: int) -> None:
        if not f.opened and f.first <= k and (f.end is None or f.end > k):
            f.opened = True
            lk._count(self.emit, FaultEvent(k, lk.name, f.spec.kind, "window_start"))
        elif f.opened and not f.closed and f.end is not None and f.end <= k:
            f.closed = True
            lk._count(self.emit, FaultEvent(k, lk.name, f.spec.kind, "window_end"))

    # -- the two directions -------------------------------------------------------------

    def send_meas(self, k: int, m: Measurement) -> None:
        """The world sends the measurement of tick ``k`` to its robot."""
        self._meas[m.robot].send(k, Item(m.k, m), self.emit)

    def deliver(self, k: int, robot: str) -> Delivery:
        """The measurement ``robot``'s agent reads at tick ``k``."""
        return self._meas[robot].receive(k, self.emit)

    def send_cmd(self, k: int, c: Command) -> None:
        """A command reached the radio at tick ``k`` (its arrival tick at the world)."""
        self._cmd[c.robot].send(k, Item(c.k, c), self.emit)

    def effective(self, k: int, robot: str) -> Delivery:
        """The command that takes effect on ``robot`` at tick ``k``, if a new one does."""
        return self._cmd[robot].receive(k, self.emit)

    def accept(self, direction: str, robot: str, msg_k: int) -> None:
        """The receiver of ``direction`` accepted ``robot``'s message of tick ``msg_k``."""
        self.links[f"{direction}/{robot}"].accept(msg_k)

    def accept_meas(self, k: int, robot: str, item: Item) -> bool:
        """The agent reads ``item``: validate it, and accept it if valid (True)."""
        if not self.validate(k, "meas", robot, item):
            return False
        self._meas[robot].accept(item.msg_k)
        if item.corrupted == "bias":
            self._biased.add((robot, item.msg_k))
        return True

    def take_command(self, k: int, robot: str) -> Effective:
        """The command that takes effect on ``robot`` at tick ``k``, validated and accepted."""
        new = self.effective(k, robot).newest
        if new is None:
            return _NO_COMMAND
        if not self.validate(k, "cmd", robot, new):
            return _REJECTED
        self._cmd[robot].accept(new.msg_k)
        tainted = new.corrupted == "bias" or (robot, new.msg_k) in self._biased
        return Effective(new.payload, new.msg_k, tainted)  # type: ignore[arg-type]

    def validate(self, k: int, direction: str, robot: str, item: Item) -> bool:
        """Whether the receiver's wire validation accepts ``item``; counts a rejection.

        Only a corrupted item can fail. It is encoded and decoded exactly as it would
        cross the bus, so the real validation (:mod:`platoon.protocol.wire`) is what catches it.
        """
        if item.corrupted != "nan":
            return True
        try:
            if isinstance(item.payload, Measurement):
                decode_meas(encode(MeasMsg(run=_RUN, seq=0, meas=item.payload)), run=_RUN)
            else:
                decode_cmd(encode(CmdMsg(run=_RUN, seq=0, cmd=item.payload)), run=_RUN)
        except ProtocolError as exc:
            self.links[f"{direction}/{robot}"].reject(k, item, str(exc), self.emit)
            return False
        return True

    def counts(self) -> dict[str, dict[str, int]]:
        """Per link, how many messages each action hit (links with faults or losses)."""
        out: dict[str, dict[str, int]] = {}
        for name, lk in sorted(self.links.items()):
            c = {a: lk.counts[a] for a in ACTIONS if lk.counts[a]}
            if set(c) - {"sent", "delivered"}:
                out[name] = c
        return out

    @property
    def has_faults(self) -> bool:
        """Whether any fault was ever installed."""
        return any(lk.faults for lk in self.links.values())
