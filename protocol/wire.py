"""Every message on the bus, and its msgpack encoding. ``docs/protocol.md`` is the spec.

Each payload is one msgpack map with string keys. Every message carries:

- ``schema``: the wire schema version, :data:`WIRE_SCHEMA`;
- ``type``: the message type, which must match the key it arrives on;
- ``run``: the run id, which must match the key's run;
- ``seq``: a per-publisher sequence number, counting from 0 on each key;
- ``k``: the integer tick; sim time is ``k * dt``.

Floats are IEEE-754 doubles (msgpack ``float 64``), so values cross the bus bit for bit.
Decoding validates types, finiteness, array shapes, run id and robot id, and raises
:class:`ProtocolError` with the reason; nothing invalid reaches a controller or the
integrator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import msgpack

from platoon.protocol.errors import PlatoonError
from platoon.protocol.messages import Command, Measurement

__all__ = [
    "MAX_DETAIL_CHARS",
    "MAX_PAYLOAD_BYTES",
    "WIRE_SCHEMA",
    "CmdMsg",
    "EventMsg",
    "FaultCtlMsg",
    "FaultMsg",
    "GainsMsg",
    "MeasMsg",
    "ProtocolError",
    "ScenarioMsg",
    "StateMsg",
    "decode_cmd",
    "decode_event",
    "decode_fault",
    "decode_fault_ctl",
    "decode_gains",
    "decode_meas",
    "decode_scenario",
    "decode_state",
    "encode",
    "peek_type",
]

#: Version of the wire format described in docs/protocol.md.
WIRE_SCHEMA: Final[int] = 1

#: Payloads larger than this are rejected before decoding (a scenario text is the largest
#: legitimate message).
MAX_PAYLOAD_BYTES: Final[int] = 1 << 20


class ProtocolError(PlatoonError, ValueError):
    """A payload that is not a valid message for its key; the message says why."""


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class MeasMsg:
    """``meas`` on ``meas/<robot>``: a robot's measurement of tick ``meas.k``."""

    run: str
    seq: int
    meas: Measurement

    @property
    def k(self) -> int:
        """Tick."""
        return self.meas.k


@dataclass(frozen=True, slots=True)
class CmdMsg:
    """``cmd`` on ``cmd/<robot>``: the reply to the measurement of tick ``cmd.k``."""

    run: str
    seq: int
    cmd: Command

    @property
    def k(self) -> int:
        """Tick of the measurement this answers."""
        return self.cmd.k


@dataclass(frozen=True, slots=True)
class StateMsg:
    """``state`` on ``state/<robot>``: the true state at tick ``k``.

    ``applied`` and ``requested`` are the ``(a, ω)`` used over ``[t_k, t_{k+1})`` (after
    and before the world's saturation); both are None for the final tick. ``fallback``,
    ``age`` and ``tainted`` are the trajectory's (:mod:`protocol.trajectory`): 0 (the
    agent's command), 1 (held) or 2 (braked); the age in ticks of the measurement behind
    the command; whether the channel biased it. They are optional on the wire (0, 0,
    false when absent, as in logs written before faults existed).
    """

    run: str
    seq: int
    k: int
    robot: str
    x: float
    y: float
    theta: float
    v: float
    applied: tuple[float, float] | None
    requested: tuple[float, float] | None
    fallback: int = 0
    age: int = 0
    tainted: bool = False


@dataclass(frozen=True, slots=True)
class GainsMsg:
    """``gains`` on ``agent/<robot>/gains``: what the agent solved at start-up."""

    run: str
    seq: int
    k: int
    robot: str
    method: str
    K: tuple[tuple[float, ...], ...]
    P: tuple[tuple[float, ...], ...]
    certificate: dict[str, Any]
    startup_s: float


@dataclass(frozen=True, slots=True)
class EventMsg:
    """``event`` on ``events``: something the world wants recorded.

    ``kind`` is one of docs/protocol.md's event kinds (``start``, ``stop``,
    ``deadline_miss``, ``agent_lost``, ``agent_joined``, ``policy``, ``rejected``, …);
    ``robot`` is None for run-wide events.
    """

    run: str
    seq: int
    k: int
    kind: str
    robot: str | None
    detail: str


@dataclass(frozen=True, slots=True)
class ScenarioMsg:
    """``scenario``: the reply of the world's scenario queryable.

    ``text`` is the scenario file as the world read it; ``seed`` and ``noise_free`` are the
    overrides the world runs it with (``seed`` None: the file's own).
    """

    run: str
    seq: int
    k: int
    text: str
    source: str
    seed: int | None
    noise_free: bool


@dataclass(frozen=True, slots=True)
class FaultMsg:
    """``fault`` on ``faults``: one applied fault (:class:`world.channel.FaultEvent`).

    ``link`` is ``meas/<robot>`` or ``cmd/<robot>``; ``fault`` the kind that acted (or
    ``receiver``); ``action`` one of ``dropped``, ``delayed``, ``duplicated``,
    ``reordered``, ``corrupted``, ``rejected``, ``superseded``, ``stale``,
    ``window_start``, ``window_end``; ``msg_k`` the tick of the message concerned.
    """

    run: str
    seq: int
    k: int
    link: str
    fault: str
    action: str
    msg_k: int | None
    detail: str


@dataclass(frozen=True, slots=True)
class FaultCtlMsg:
    """``fault_ctl`` on ``control/fault``: a live fault request (``platoon fault``).

    ``op`` is ``add`` (``spec`` is the fault, as a ``[[fault]]`` table with ``start`` and
    ``end`` relative to the tick the world applies it) or ``clear`` (end every fault on
    the links that ``robot`` and ``link`` select; None selects all).
    """

    run: str
    seq: int
    k: int
    op: str
    spec: dict[str, Any] | None
    robot: str | None
    link: str | None


Message = MeasMsg | CmdMsg | StateMsg | GainsMsg | EventMsg | ScenarioMsg | FaultMsg | FaultCtlMsg


# --------------------------------------------------------------------------- encoding


def _header(kind: str, run: str, seq: int, k: int) -> dict[str, Any]:
    return {"schema": WIRE_SCHEMA, "type": kind, "run": run, "seq": seq, "k": k}


def encode(msg: Message) -> bytes:
    """The msgpack payload of ``msg``."""
    if isinstance(msg, MeasMsg):
        m = msg.meas
        d = _header("meas", msg.run, msg.seq, m.k)
        d.update(robot=m.robot, pos=list(m.pos), vel=list(m.vel), theta=m.theta, v=m.v)
    elif isinstance(msg, CmdMsg):
        c = msg.cmd
        d = _header("cmd", msg.run, msg.seq, c.k)
        d.update(robot=c.robot, a=c.a, omega=c.omega, u=list(c.u), u_fb=list(c.u_fb))
    elif isinstance(msg, StateMsg):
        d = _header("state", msg.run, msg.seq, msg.k)
        d.update(
            robot=msg.robot,
            x=msg.x,
            y=msg.y,
            theta=msg.theta,
            v=msg.v,
            applied=None if msg.applied is None else list(msg.applied),
            requested=None if msg.requested is None else list(msg.requested),
            fallback=msg.fallback,
            age=msg.age,
            tainted=msg.tainted,
        )
    elif isinstance(msg, GainsMsg):
        d = _header("gains", msg.run, msg.seq, msg.k)
        d.update(
            robot=msg.robot,
            method=msg.method,
            K=[list(r) for r in msg.K],
            P=[list(r) for r in msg.P],
            certificate=msg.certificate,
            startup_s=msg.startup_s,
        )
    elif isinstance(msg, EventMsg):
        d = _header("event", msg.run, msg.seq, msg.k)
        d.update(kind=msg.kind, robot=msg.robot, detail=msg.detail)
    elif isinstance(msg, ScenarioMsg):
        d = _header("scenario", msg.run, msg.seq, msg.k)
        d.update(text=msg.text, source=msg.source, seed=msg.seed, noise_free=msg.noise_free)
    elif isinstance(msg, FaultMsg):
        d = _header("fault", msg.run, msg.seq, msg.k)
        d.update(
            link=msg.link, fault=msg.fault, action=msg.action, msg_k=msg.msg_k, detail=msg.detail
        )
    elif isinstance(msg, FaultCtlMsg):
        d = _header("fault_ctl", msg.run, msg.seq, msg.k)
        d.update(op=msg.op, spec=msg.spec, robot=msg.robot, link=msg.link)
    else:  # pragma: no cover - the union is closed
        raise TypeError(f"not a message: {type(msg).__name__}")
    return msgpack.packb(d, use_bin_type=True)


# --------------------------------------------------------------------------- decoding


#: What msgpack raises on malformed input: ExtraData, FormatError and invalid UTF-8 are
#: ValueErrors, StackError is an UnpackException, and an unhashable map key a TypeError.
_UNPACK_ERRORS = (ValueError, TypeError, msgpack.exceptions.UnpackException)


def _unpack(payload: bytes, kind: str, run: str) -> dict[str, Any]:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except _UNPACK_ERRORS as exc:
        raise ProtocolError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(d, dict):
        raise ProtocolError(f"expected a map, got {type(d).__name__}")
    if not all(isinstance(key, str) for key in d):
        raise ProtocolError("map keys must be strings")
    schema = d.get("schema")
    if type(schema) is not int or schema != WIRE_SCHEMA:
        raise ProtocolError(f"schema {_show(d.get('schema'))}, expected {WIRE_SCHEMA}")
    if d.get("type") != kind:
        raise ProtocolError(f"type {_show(d.get('type'))} on a {kind!r} key")
    if d.get("run") != run:
        raise ProtocolError(f"run {_show(d.get('run'))}, expected {run!r}")
    return d


def peek_type(payload: bytes) -> str | None:
    """The ``type`` field of a payload, or None if it has none (for recorders)."""
    try:
        d = msgpack.unpackb(payload, raw=False)
    except _UNPACK_ERRORS:
        return None
    t = d.get("type") if isinstance(d, dict) else None
    return t if isinstance(t, str) else None


def _fields(
    d: dict[str, Any], allowed: frozenset[str], optional: frozenset[str] = frozenset()
) -> None:
    extra = set(d) - allowed - optional
    if extra:
        raise ProtocolError(f"unknown fields {sorted(extra)}")
    missing = allowed - set(d)
    if missing:
        raise ProtocolError(f"missing fields {sorted(missing)}")


def _int(d: dict[str, Any], name: str) -> int:
    v = d[name]
    if not isinstance(v, int) or isinstance(v, bool) or v < 0 or v >= 1 << 63:
        raise ProtocolError(f"{name} must be an integer in [0, 2^63), got {_show(v)}")
    return v


def _number(v: Any, label: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (float, int)):
        raise ProtocolError(f"{label} must be a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise ProtocolError(f"{label} must be finite, got {f}")
    return f


def _float(d: dict[str, Any], name: str) -> float:
    return _number(d[name], name)


def _vec2(d: dict[str, Any], name: str) -> tuple[float, float]:
    v = d[name]
    if not isinstance(v, list) or len(v) != 2:
        raise ProtocolError(f"{name} must be a list of 2 numbers")
    return (_number(v[0], f"{name}[0]"), _number(v[1], f"{name}[1]"))


def _opt_vec2(d: dict[str, Any], name: str) -> tuple[float, float] | None:
    return None if d[name] is None else _vec2(d, name)


#: Longest ``detail`` of an event or a fault message, in characters.
MAX_DETAIL_CHARS: Final[int] = 4096
#: Longest rendering of a received value inside an error message.
_SHOW_CHARS = 80


def _show(v: Any) -> str:
    """``repr(v)``, cut short: a refused value must not make a huge error message."""
    text = repr(v)
    return text if len(text) <= _SHOW_CHARS else text[: _SHOW_CHARS - 1] + "…"


def _str(d: dict[str, Any], name: str, *, limit: int = 256) -> str:
    v = d[name]
    if not isinstance(v, str) or len(v) > limit:
        raise ProtocolError(f"{name} must be a string of at most {limit} characters")
    return v


#: Deepest nesting accepted in free-form maps (the gains certificate).
_MAX_DEPTH = 8


def _json_value(v: Any, label: str, depth: int) -> Any:
    """``v`` if it is JSON data (str-keyed maps, lists, str, finite numbers, bool, nil)."""
    if depth > _MAX_DEPTH:
        raise ProtocolError(f"{label} is nested deeper than {_MAX_DEPTH}")
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        return _number(v, label)

    if isinstance(v, list):
        return [_json_value(x, f"{label}[{i}]", depth + 1) for i, x in enumerate(v)]
    if isinstance(v, dict):
        if not all(isinstance(key, str) for key in v):
            raise ProtocolError(f"{label} map keys must be strings")
        return {key: _json_value(x, f"{label}.{key}", depth + 1) for key, x in v.items()}
    raise ProtocolError(f"{label} holds a {type(v).__name__}, which is not JSON data")


def _bool(d: dict[str, Any], name: str) -> bool:

    v = d[name]
    if not isinstance(v, bool):
        raise ProtocolError(f"{name} must be a boolean, got {type(v).__name__}")
    return v


def _robot(d: dict[str, Any], robot: str | None) -> str:
    r = _str(d, "robot", limit=64)
    if robot is not None and r != robot:
        raise ProtocolError(f"robot {_show(r)} on the key of robot {robot!r}")
    return r


def _matrix(d: dict[str, Any], name: str, rows: int, cols: int) -> tuple[tuple[float, ...], ...]:
    v = d[name]
    if (
        not isinstance(v, list)
        or len(v) != rows
        or not all(isinstance(r, list) and len(r) == cols for r in v)
    ):
        raise ProtocolError(f"{name} must be a {rows}x{cols} list of lists")
    return tuple(
        tuple(_number(x, f"{name}[{i}][{j}]") for j, x in enumerate(r)) for i, r in enumerate(v)
    )


_HEADER = frozenset({"schema", "type", "run", "seq", "k"})
_MEAS = _HEADER | {"robot", "pos", "vel", "theta", "v"}
_CMD = _HEADER | {"robot", "a", "omega", "u", "u_fb"}
_STATE = _HEADER | {"robot", "x", "y", "theta", "v", "applied", "requested"}
_GAINS = _HEADER | {"robot", "method", "K", "P", "certificate", "startup_s"}
_EVENT = _HEADER | {"kind", "robot", "detail"}
_SCENARIO = _HEADER | {"text", "source", "seed", "noise_free"}
_STATE_OPTIONAL = frozenset({"fallback", "age", "tainted"})
_FAULT = _HEADER | {"link", "fault", "action", "msg_k", "detail"}
_FAULT_CTL = _HEADER | {"op", "spec", "robot", "link"}


def decode_meas(payload: bytes, *, run: str, robot: str | None = None) -> MeasMsg:
    """Decode and validate a ``meas`` payload for ``run`` (and ``robot``, if given)."""
    d = _unpack(payload, "meas", run)
    _fields(d, _MEAS)
    meas = Measurement(
        k=_int(d, "k"),
        robot=_robot(d, robot),
        pos=_vec2(d, "pos"),
        vel=_vec2(d, "vel"),
        theta=_float(d, "theta"),
        v=_float(d, "v"),
    )
    return MeasMsg(run=run, seq=_int(d, "seq"), meas=meas)


def decode_cmd(payload: bytes, *, run: str, robot: str | None = None) -> CmdMsg:
    """Decode and validate a ``cmd`` payload. Non-finite ``a`` or ``ω`` is rejected here."""
    d = _unpack(payload, "cmd", run)
    _fields(d, _CMD)
    cmd = Command(
        k=_int(d, "k"),
        robot=_robot(d, robot),
        a=_float(d, "a"),
        omega=_float(d, "omega"),
        u=_vec2(d, "u"),
        u_fb=_vec2(d, "u_fb"),
    )
    return CmdMsg(run=run, seq=_int(d, "seq"), cmd=cmd)


def decode_state(payload: bytes, *, run: str, robot: str | None = None) -> StateMsg:
    """Decode and validate a ``state`` payload."""
    d = _unpack(payload, "state", run)
    _fields(d, _STATE, _STATE_OPTIONAL)
    fallback = _int(d, "fallback") if "fallback" in d else 0
    if fallback not in (0, 1, 2):
        raise ProtocolError(f"fallback must be 0, 1 or 2, got {fallback}")
    return StateMsg(
        run=run,
        seq=_int(d, "seq"),
        k=_int(d, "k"),
        robot=_robot(d, robot),
        x=_float(d, "x"),
        y=_float(d, "y"),
        theta=_float(d, "theta"),
        v=_float(d, "v"),
        applied=_opt_vec2(d, "applied"),
        requested=_opt_vec2(d, "requested"),
        fallback=fallback,
        age=_age(d),
        tainted=_bool(d, "tainted") if "tainted" in d else False,
    )


def _age(d: dict[str, Any]) -> int:
    """``age`` of a state: ticks, or −1 while braking; 0 when absent (older logs)."""
    if "age" not in d:
        return 0
    v = d["age"]
    if v == -1 and type(v) is int:
        return -1
    return _int(d, "age")


def decode_gains(payload: bytes, *, run: str, robot: str | None = None) -> GainsMsg:
    """Decode and validate a ``gains`` payload (K must be 2x4 and P 4x4, both finite)."""
    d = _unpack(payload, "gains", run)
    _fields(d, _GAINS)
    cert = _json_value(d["certificate"], "certificate", 0)
    if not isinstance(cert, dict):
        raise ProtocolError("certificate must be a map")
    return GainsMsg(
        run=run,
        seq=_int(d, "seq"),
        k=_int(d, "k"),
        robot=_robot(d, robot),
        method=_str(d, "method", limit=32),
        K=_matrix(d, "K", 2, 4),
        P=_matrix(d, "P", 4, 4),
        certificate=cert,
        startup_s=_float(d, "startup_s"),
    )


def decode_event(payload: bytes, *, run: str) -> EventMsg:
    """Decode and validate an ``event`` payload."""
    d = _unpack(payload, "event", run)
    _fields(d, _EVENT)
    robot = None if d["robot"] is None else _str(d, "robot", limit=64)
    return EventMsg(
        run=run,
        seq=_int(d, "seq"),
        k=_int(d, "k"),
        kind=_str(d, "kind", limit=64),
        robot=robot,
        detail=_str(d, "detail", limit=MAX_DETAIL_CHARS),
    )


def decode_scenario(payload: bytes, *, run: str) -> ScenarioMsg:
    """Decode and validate the scenario queryable's reply."""
    d = _unpack(payload, "scenario", run)
    _fields(d, _SCENARIO)
    return ScenarioMsg(
        run=run,
        seq=_int(d, "seq"),
        k=_int(d, "k"),
        text=_str(d, "text", limit=MAX_PAYLOAD_BYTES),
        source=_str(d, "source", limit=4096),
        seed=None if d["seed"] is None else _int(d, "seed"),
        noise_free=_bool(d, "noise_free"),
    )


def decode_fault(payload: bytes, *, run: str) -> FaultMsg:
    """Decode and validate a ``fault`` payload."""
    d = _unpack(payload, "fault", run)
    _fields(d, _FAULT)
    return FaultMsg(
        run=run,
        seq=_int(d, "seq"),
        k=_int(d, "k"),
        link=_str(d, "link", limit=128),
        fault=_str(d, "fault", limit=32),
        action=_str(d, "action", limit=32),
        msg_k=None if d["msg_k"] is None else _int(d, "msg_k"),
        detail=_str(d, "detail", limit=MAX_DETAIL_CHARS),
    )


def decode_fault_ctl(payload: bytes, *, run: str) -> FaultCtlMsg:
    """Decode a live fault request; the fault itself is validated by the world."""
    d = _unpack(payload, "fault_ctl", run)
    _fields(d, _FAULT_CTL)
    op = _str(d, "op", limit=16)
    if op not in ("add", "clear"):
        raise ProtocolError(f"op must be 'add' or 'clear', got {op!r}")
    spec = None if d["spec"] is None else _json_value(d["spec"], "spec", 0)
    if spec is not None and not isinstance(spec, dict):
        raise ProtocolError("spec must be a map")
    if op == "add" and spec is None:
        raise ProtocolError("op 'add' needs a spec")
    return FaultCtlMsg(
        run=run,
        seq=_int(d, "seq"),
        k=_int(d, "k"),
        op=op,
        spec=spec,
        robot=None if d["robot"] is None else _str(d, "robot", limit=64),
        link=None if d["link"] is None else _str(d, "link", limit=16),
    )
