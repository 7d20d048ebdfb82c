"""Every message on the bus, and its msgpack encoding. ``docs/protocol.md`` is the spec.

Each payload is one msgpack map with string keys. Every message carries the header
(:data:`platoon.protocol.fields.HEADER`):

- ``schema``: the wire schema version, :data:`WIRE_SCHEMA`;
- ``type``: the message type, which must match the key it arrives on;
- ``run``: the run id, which must match the key's run;
- ``seq``: a per-publisher sequence number, counting from 0 on each key;
- ``k``: the integer tick; sim time is ``k * dt``.

Each message type is declared once, below (its body fields with their rules, units and
meanings as :class:`~platoon.protocol.fields.Wire` metadata); :func:`encode` and the
``decode_*`` functions, the JSON Schemas and CSV columns of ``platoon export`` and the
field tables of docs/protocol.md are all derived from those declarations.

Floats are IEEE-754 doubles (msgpack ``float 64``), so values cross the bus bit for bit.
Decoding validates types, finiteness, array shapes, run id and robot id, field by field in
the order of the declaration (the header's ``seq`` and ``k`` first), and raises
:class:`ProtocolError` with the reason of the first field that fails; nothing invalid
reaches a controller or the integrator.
"""

from __future__ import annotations

import math
import operator
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Final, Literal, TypeVar

import msgpack
import msgspec

from platoon.protocol.constants import FAULT_NAME_CHARS
from platoon.protocol.errors import PlatoonError
from platoon.protocol.fields import HEADER, INT_MAX, FieldSpec, Wire, wire_fields
from platoon.protocol.messages import ROBOT_ID_CHARS, Command, Measurement, Robot, Vec2

__all__ = [
    "DEFAULT_STR_CHARS",
    "MAX_DETAIL_CHARS",
    "MAX_JSON_DEPTH",
    "MAX_PAYLOAD_BYTES",
    "MESSAGE_TYPES",
    "RECORD_TYPES",
    "WIRE_SCHEMA",
    "CmdMsg",
    "EventMsg",
    "FaultCtlMsg",
    "FaultMsg",
    "GainsMsg",
    "LivelinessRecord",
    "MeasMsg",
    "Message",
    "ProtocolError",
    "ScenarioMsg",
    "StateMsg",
    "decode",
    "decode_checked",
    "decode_cmd",
    "decode_event",
    "decode_fault",
    "decode_fault_ctl",
    "decode_gains",
    "decode_meas",
    "decode_scenario",
    "decode_state",
    "encode",
    "message_fields",
    "peek_type",
]

#: Version of the wire format described in docs/protocol.md.
WIRE_SCHEMA: Final[int] = 1

#: Payloads larger than this are rejected before decoding (a scenario text is the largest
#: legitimate message).
MAX_PAYLOAD_BYTES: Final[int] = 1 << 20

#: Longest ``detail`` of an event or a fault message, in characters.
MAX_DETAIL_CHARS: Final[int] = 4096
#: Longest string of a field that declares no limit of its own, in characters.
DEFAULT_STR_CHARS: Final[int] = 256


class ProtocolError(PlatoonError, ValueError):
    """A payload that is not a valid message for its key; the message says why."""


_Matrix = tuple[tuple[float, ...], ...]


# --------------------------------------------------------------------------- messages


class MeasMsg(msgspec.Struct, frozen=True):
    """``meas`` on ``meas/<robot>``: a robot's measurement of tick ``meas.k``.

    The body's fields are :class:`~platoon.protocol.messages.Measurement`'s.
    """

    TYPE: ClassVar[str] = "meas"
    BODY: ClassVar[type] = Measurement

    run: str
    seq: int
    meas: Measurement

    @property
    def k(self) -> int:
        """Tick."""
        return self.meas.k


class CmdMsg(msgspec.Struct, frozen=True):
    """``cmd`` on ``cmd/<robot>``: the reply to the measurement of tick ``cmd.k``.

    The body's fields are :class:`~platoon.protocol.messages.Command`'s.
    """

    TYPE: ClassVar[str] = "cmd"
    BODY: ClassVar[type] = Command

    run: str
    seq: int
    cmd: Command

    @property
    def k(self) -> int:
        """Tick of the measurement this answers."""
        return self.cmd.k


class StateMsg(msgspec.Struct, frozen=True):
    """``state`` on ``state/<robot>``: the true state at tick ``k``.

    ``applied`` and ``requested`` are the ``(a, ω)`` used over ``[t_k, t_{k+1})`` (after
    and before the world's saturation); both are None for the final tick. ``fallback``,
    ``age`` and ``tainted`` are the trajectory's (:mod:`platoon.protocol.trajectory`):
    they are optional on the wire (0, 0, false when absent, as in logs written before
    faults existed).
    """

    TYPE: ClassVar[str] = "state"

    run: str
    seq: int
    k: int
    robot: Robot
    x: Annotated[float, Wire("number", "m", "position")]
    y: Annotated[float, Wire("number", "m", "position")]
    theta: Annotated[
        float,
        Wire(
            "number",
            "rad",
            "heading, wrapped to (−π, π] after each step (tick 0 is the scenario's start value)",
        ),
    ]
    v: Annotated[float, Wire("number", "m/s", "speed")]
    applied: Annotated[
        Vec2 | None,
        Wire(
            "vec",
            "m/s², rad/s",
            "the inputs used over `[t_k, t_{k+1})`, after saturation",
            parts=("a", "omega"),
        ),
    ]
    requested: Annotated[
        Vec2 | None,
        Wire(
            "vec",
            "m/s², rad/s",
            "the same before saturation (the agent's, or the loss policy's)",
            parts=("a", "omega"),
        ),
    ]
    fallback: Annotated[
        int,
        Wire(
            "int",
            doc="what the robot applied: `0` a new command, `1` a hold of its last one, "
            "`2` a brake (the loss policy)",
            choices=(0, 1, 2),
            optional=True,
        ),
    ] = 0
    age: Annotated[
        int,
        Wire(
            "int",
            "ticks",
            "`k` minus the tick of the measurement the applied command answers; `−1` while braking",
            minimum=-1,
            optional=True,
        ),
    ] = 0
    tainted: Annotated[
        bool,
        Wire(
            "bool",
            doc="the applied command derives from a payload that the channel biased "
            '(`corrupt` with `mode = "bias"`)',
            optional=True,
        ),
    ] = False


class GainsMsg(msgspec.Struct, frozen=True):
    """``gains`` on ``agent/<robot>/gains``: what the agent solved at start-up."""

    TYPE: ClassVar[str] = "gains"

    run: str
    seq: int
    k: int
    robot: Robot
    method: Annotated[
        str, Wire("str", doc="design method, e.g. `decay`, `input-bound`, `noise`", limit=32)
    ]
    K: Annotated[_Matrix, Wire("matrix", doc="feedback gain, row by row", shape=(2, 4))]
    P: Annotated[_Matrix, Wire("matrix", doc="Lyapunov matrix, row by row", shape=(4, 4))]
    certificate: Annotated[
        dict[str, Any],
        Wire("json-map", doc="the design's certificate; its contents are not validated"),
    ]
    startup_s: Annotated[
        float, Wire("number", "s", "wall time from the agent's start to having solved")
    ]
    law: Annotated[
        str | None,
        Wire(
            "str",
            doc="the control law the agent declares it runs: `paper` (laws (9) and (22)), "
            "`string-stable` (law (22) with the predecessor's command fed forward), or nil: "
            "its own. The verdict computes every command of a built-in law again",
            limit=32,
            optional=True,
        ),
    ] = None


class EventMsg(msgspec.Struct, frozen=True):
    """``event`` on ``events``: something the world wants recorded.

    ``kind`` is one of docs/protocol.md's event kinds (``start``, ``stop``,
    ``deadline_miss``, ``agent_lost``, ``agent_joined``, ``policy``, ``rejected``, …);
    ``robot`` is None for run-wide events.
    """

    TYPE: ClassVar[str] = "event"

    run: str
    seq: int
    k: int
    kind: Annotated[str, Wire("str", doc="see [Events](#events)", limit=64)]
    robot: Annotated[
        str | None,
        Wire("str", doc="the robot concerned; nil for run-wide events", limit=ROBOT_ID_CHARS),
    ]
    detail: Annotated[str, Wire("str", doc="human-readable text", limit=MAX_DETAIL_CHARS)]


class ScenarioMsg(msgspec.Struct, frozen=True):
    """``scenario``: the reply of the world's scenario queryable.

    ``text`` is the scenario file as the world read it; ``seed`` and ``noise_free`` are the
    overrides the world runs it with (``seed`` None: the file's own).
    """

    TYPE: ClassVar[str] = "scenario"

    run: str
    seq: int
    k: int
    text: Annotated[
        str,
        Wire(
            "str",
            doc="the scenario TOML file as the world read it (its overrides are **not** "
            "applied to the text)",
            limit=MAX_PAYLOAD_BYTES,
        ),
    ]
    source: Annotated[str, Wire("str", doc="where the world read it (its file path)", limit=4096)]
    seed: Annotated[
        int | None,
        Wire("int", doc="the world's `--seed` override; nil means the file's own `sim.seed`"),
    ]
    noise_free: Annotated[
        bool,
        Wire("bool", doc="the world's `--noise-free` override: every sensor's noise is off"),
    ]


class FaultMsg(msgspec.Struct, frozen=True):
    """``fault`` on ``faults``: one applied fault (:class:`platoon.world.channel.FaultEvent`)."""

    TYPE: ClassVar[str] = "fault"

    run: str
    seq: int
    k: int
    link: Annotated[str, Wire("str", doc="`meas/<robot>` or `cmd/<robot>`", limit=128)]
    fault: Annotated[
        str,
        Wire(
            "str",
            doc="the fault kind that acted (`drop`, `delay`, …), or `receiver` for "
            "`superseded`, `stale` and `rejected`",
            limit=32,
        ),
    ]
    action: Annotated[
        str,
        Wire(
            "str",
            doc="`dropped`, `delayed`, `duplicated`, `reordered`, `corrupted`, `rejected`, "
            "`superseded`, `stale`, `window_start` or `window_end`",
            limit=32,
        ),
    ]
    msg_k: Annotated[
        int | None,
        Wire(
            "int",
            doc="the tick of the message concerned: the measurement's tick, or the tick of "
            "the measurement a command answers; nil for `window_start` and `window_end`",
        ),
    ]
    detail: Annotated[
        str,
        Wire(
            "str",
            doc="`<n> ticks` for `delayed`, `+<n> ticks` for `reordered`, `<field> NaN` or "
            "`<field> +<bias>` for `corrupted`, the `ProtocolError` message for `rejected`; "
            "empty otherwise",
            limit=MAX_DETAIL_CHARS,
        ),
    ]


class FaultCtlMsg(msgspec.Struct, frozen=True):
    """``fault_ctl`` on ``control/fault``: a live fault request (``platoon fault``).

    ``op`` is ``add`` (``spec`` is the fault, as a ``[[fault]]`` table with ``start`` and
    ``end`` relative to the tick the world applies it, and its ``name`` if it has one),
    ``clear`` (end every fault on the links that ``robot`` and ``link`` select; None
    selects all), ``remove`` (end the fault called ``name``) or ``list`` (the faults the
    world has).
    """

    TYPE: ClassVar[str] = "fault_ctl"

    run: str
    seq: int
    k: int
    op: Annotated[
        str,
        Wire(
            "str",
            doc="`add`, `clear`, `remove` or `list`",
            limit=16,
            choices=("add", "clear", "remove", "list"),
        ),
    ]
    spec: Annotated[
        dict[str, Any] | None,
        Wire(
            "json-map",
            doc="`add`: the fault, as a `[[fault]]` table of a scenario (string keys, JSON "
            "values), its `name` included; `start` and `end` count sim seconds from the "
            "tick the world applies it. Required for `add`.",
        ),
    ]
    robot: Annotated[
        str | None,
        Wire(
            "str",
            doc="`clear`: only this robot's links; nil for every robot",
            limit=ROBOT_ID_CHARS,
        ),
    ]
    link: Annotated[
        str | None,
        Wire("str", doc="`clear`: only this direction, `meas` or `cmd`; nil for both", limit=16),
    ]
    name: Annotated[
        str | None,
        Wire(
            "str",
            doc="`remove`: the name of the fault to end; nil for the other ops. Absent in "
            "requests older than it (nil)",
            limit=FAULT_NAME_CHARS,
            optional=True,
        ),
    ] = None

    #: Rules across fields: ``add`` needs a ``spec``, ``remove`` a ``name``.
    NEEDS: ClassVar[tuple[tuple[str, Any, str], ...]] = (
        ("op", "add", "spec"),
        ("op", "remove", "name"),
    )


class LivelinessRecord(msgspec.Struct, frozen=True):
    """``liveliness``: the recorder's record of a token appearing or disappearing.

    Liveliness tokens carry no payload on the bus; the recorder writes this record on the
    token's key (``alive/...``) so that a log holds them. Its header has no ``seq`` or ``k``.
    """

    TYPE: ClassVar[str] = "liveliness"
    HEADER_NAMES: ClassVar[tuple[str, ...]] = ("schema", "type", "run")

    run: str
    key: Annotated[
        str, Wire("str", doc="the liveliness token's key (the channel's topic)", limit=4096)
    ]
    alive: Annotated[bool, Wire("bool", doc="true: the token appeared; false: it disappeared")]


Message = MeasMsg | CmdMsg | StateMsg | GainsMsg | EventMsg | ScenarioMsg | FaultMsg | FaultCtlMsg

#: Every message type of the bus, by its ``type``.
MESSAGE_TYPES: Final[dict[str, type[Message]]] = {
    cls.TYPE: cls  # type: ignore[misc]
    for cls in (MeasMsg, CmdMsg, StateMsg, GainsMsg, EventMsg, ScenarioMsg, FaultMsg, FaultCtlMsg)
}
#: Every record type a log holds: the bus's messages and the recorder's liveliness records.
RECORD_TYPES: Final[dict[str, type[Message | LivelinessRecord]]] = {
    **MESSAGE_TYPES,
    LivelinessRecord.TYPE: LivelinessRecord,
}


def _header(cls: type) -> tuple[FieldSpec, ...]:
    names = getattr(cls, "HEADER_NAMES", None)
    return HEADER if names is None else tuple(f for f in HEADER if f.name in names)


def message_fields(cls: type[Message | LivelinessRecord]) -> tuple[FieldSpec, ...]:
    """The fields of record type ``cls`` in wire order: the header, then the body."""
    return _header(cls) + _body_fields(cls)


def _body_fields(cls: type) -> tuple[FieldSpec, ...]:
    return wire_fields(getattr(cls, "BODY", cls))


# --------------------------------------------------------------------------- encoding


def encode(msg: Message | LivelinessRecord) -> bytes:
    """The msgpack payload of ``msg``, its fields in wire order.

    The payload is built by msgspec from the message type's flat wire struct
    (:data:`_COMPILED`); a message holding a value msgspec does not encode, and every
    message of a type with a free-form map or a matrix (whose values msgspec would accept
    more widely), is built by msgpack-python, whose bytes are the same for every value
    both encode (``tests/test_wire.py`` checks it).
    """
    cls = type(msg)
    compiled = _COMPILED.get(cls)
    if compiled is None:
        raise TypeError(f"not a message: {cls.__name__}")
    plan = compiled.plan
    body = getattr(msg, plan.body_attr) if plan.body_attr else msg
    if compiled.decoder is None:
        # A free-form map (or matrix) field: msgspec would encode values msgpack-python
        # refuses (sets, datetimes, enums), which the checks would then reject on arrival.
        return _encode_dict(msg, plan, body)
    try:
        return _ENCODER.encode(compiled.pack(msg, body))
    except (TypeError, msgspec.EncodeError):
        return _encode_dict(msg, plan, body)


def _encode_dict(msg: Message | LivelinessRecord, plan: _Plan, body: Any) -> bytes:
    """:func:`encode` by a map built field by field (the reference encoding)."""
    d: dict[str, Any] = {"schema": WIRE_SCHEMA, "type": plan.type, "run": msg.run}
    if plan.sequenced:
        d["seq"] = msg.seq  # type: ignore[union-attr]
        d["k"] = body.k
    for name in plan.names:
        d[name] = getattr(body, name)
    return msgpack.packb(d, use_bin_type=True)


# --------------------------------------------------------------------------- decoding


#: What msgpack raises on malformed input: ExtraData, FormatError and invalid UTF-8 are
#: ValueErrors, StackError is an UnpackException, and an unhashable map key a TypeError.
_UNPACK_ERRORS = (ValueError, TypeError, msgpack.exceptions.UnpackException)

#: Longest rendering of a received value inside an error message.
_SHOW_CHARS = 80
#: Deepest nesting accepted in free-form maps (the gains certificate, a fault spec).
MAX_JSON_DEPTH: Final[int] = 8


def _show(v: Any) -> str:
    """``repr(v)``, cut short: a refused value must not make a huge error message."""
    text = repr(v)
    return text if len(text) <= _SHOW_CHARS else text[: _SHOW_CHARS - 1] + "…"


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


def _int(v: Any, name: str) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < 0 or v > INT_MAX:
        raise ProtocolError(f"{name} must be an integer in [0, 2^63), got {_show(v)}")
    return v


def _number(v: Any, label: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (float, int)):
        raise ProtocolError(f"{label} must be a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise ProtocolError(f"{label} must be finite, got {f}")
    return f


def _json_value(v: Any, label: str, depth: int) -> Any:
    """``v`` if it is JSON data (str-keyed maps, lists, str, finite numbers, bool, nil)."""
    if depth > MAX_JSON_DEPTH:
        raise ProtocolError(f"{label} is nested deeper than {MAX_JSON_DEPTH}")
    if v is None or isinstance(v, (bool, str, int)):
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


def _one_of(choices: tuple[Any, ...]) -> str:
    shown = [repr(c) for c in choices]
    return ", ".join(shown[:-1]) + " or " + shown[-1]


#: A field's check: ``(value, the key's robot or None) -> the decoded value``.
_Check = Callable[[Any, "str | None"], Any]


def _checker(f: FieldSpec) -> _Check:
    """The decoder's check of one declared field."""
    w, name = f.wire, f.name
    if w.kind == "int":
        top = INT_MAX if w.maximum is None else w.maximum

        def check(v: Any, robot: str | None) -> Any:
            if w.minimum < 0 and v == w.minimum and type(v) is int:
                return v  # the one negative value the field admits (age = -1)
            n = _int(v, name)
            if w.choices and n not in w.choices:
                raise ProtocolError(f"{name} must be {_one_of(w.choices)}, got {_show(v)}")
            if n > top:
                raise ProtocolError(f"{name} must be at most {top}, got {n}")
            return n

    elif w.kind == "number":

        def check(v: Any, robot: str | None) -> Any:
            return _number(v, name)

    elif w.kind == "str":
        limit = DEFAULT_STR_CHARS if w.limit is None else w.limit

        def check(v: Any, robot: str | None) -> Any:
            if not isinstance(v, str) or len(v) > limit:
                raise ProtocolError(f"{name} must be a string of at most {limit} characters")
            if w.key_robot and robot is not None and v != robot:
                raise ProtocolError(f"robot {_show(v)} on the key of robot {robot!r}")
            if w.choices and v not in w.choices:
                raise ProtocolError(f"{name} must be {_one_of(w.choices)}, got {v!r}")
            return v

    elif w.kind == "bool":

        def check(v: Any, robot: str | None) -> Any:
            if not isinstance(v, bool):
                raise ProtocolError(f"{name} must be a boolean, got {type(v).__name__}")
            return v

    elif w.kind == "vec":
        n = len(w.parts)

        def check(v: Any, robot: str | None) -> Any:
            if not isinstance(v, list) or len(v) != n:
                raise ProtocolError(f"{name} must be a list of {n} numbers")
            return tuple(_number(x, f"{name}[{i}]") for i, x in enumerate(v))

    elif w.kind == "matrix":
        rows, cols = w.shape

        def check(v: Any, robot: str | None) -> Any:
            if (
                not isinstance(v, list)
                or len(v) != rows
                or not all(isinstance(r, list) and len(r) == cols for r in v)
            ):
                raise ProtocolError(f"{name} must be a {rows}x{cols} list of lists")
            return tuple(
                tuple(_number(x, f"{name}[{i}][{j}]") for j, x in enumerate(r))
                for i, r in enumerate(v)
            )

    elif w.kind == "json-map":

        def check(v: Any, robot: str | None) -> Any:
            data = _json_value(v, name, 0)
            if not isinstance(data, dict):
                raise ProtocolError(f"{name} must be a map")
            return data

    else:  # pragma: no cover - Wire validates its kind
        raise AssertionError(w.kind)
    if not f.nullable:
        return check

    def nullable(v: Any, robot: str | None) -> Any:
        return None if v is None else check(v, robot)

    return nullable


@dataclass(frozen=True, slots=True)
class _Plan:
    """How to encode and decode one message type, derived once from its declaration."""

    type: str
    body_attr: str | None  # the attribute holding the body (meas, cmd), or None: flat
    body: type
    names: tuple[str, ...]  # the body's wire fields, in order
    checks: tuple[tuple[str, _Check, bool, Any], ...]  # name, check, optional, default
    sequenced: bool  # the header has seq and k
    needs: tuple[tuple[str, Any, str], ...]  # rules across fields (the type's NEEDS)
    required: frozenset[str]
    optional: frozenset[str]


def _plan(cls: type) -> _Plan:
    body_cls = getattr(cls, "BODY", None)
    body_attr = None
    if body_cls is not None:
        body_attr = next(n for n in cls.__struct_fields__ if n not in ("run", "seq"))
    specs = _body_fields(cls)
    header = {f.name for f in _header(cls)}
    return _Plan(
        type=cls.TYPE,  # type: ignore[attr-defined]
        body_attr=body_attr,
        body=body_cls or cls,
        names=tuple(f.name for f in specs),
        checks=tuple((f.name, _checker(f), f.wire.optional, f.default) for f in specs),
        sequenced="seq" in header,
        needs=getattr(cls, "NEEDS", ()),
        required=frozenset(header | {f.name for f in specs if not f.wire.optional}),
        optional=frozenset(f.name for f in specs if f.wire.optional),
    )


_PLANS: Final[dict[type, _Plan]] = {cls: _plan(cls) for cls in RECORD_TYPES.values()}

M = TypeVar("M", bound=Message | LivelinessRecord)


def decode(cls: type[M], payload: bytes, *, run: str, robot: str | None = None) -> M:
    """Decode and validate a payload of message type ``cls`` for ``run`` (and ``robot``).

    A payload goes first through msgspec's compiled decoder of the type's flat wire
    struct (:data:`_COMPILED`), which accepts only what the field-by-field checks accept;
    one it refuses is decoded again by those checks (:func:`decode_checked`), which name
    the first rule it breaks. Both give the same message for every payload they accept.

    Raises
    ------
    ProtocolError
        The first rule the payload breaks, in the order of the declaration.
    """
    compiled = _COMPILED[cls]
    if compiled.decoder is not None and len(payload) <= MAX_PAYLOAD_BYTES:
        try:
            wire = compiled.decoder.decode(payload)
        except msgspec.DecodeError:  # ValidationError included
            pass
        else:
            msg = compiled.unpack(wire, run, robot)
            if msg is not None:
                return msg  # type: ignore[no-any-return]
    return decode_checked(cls, payload, run=run, robot=robot)


def decode_checked(cls: type[M], payload: bytes, *, run: str, robot: str | None = None) -> M:
    """:func:`decode` by the field-by-field checks alone, which name the rule broken."""
    plan = _PLANS[cls]
    d = _unpack(payload, plan.type, run)
    extra = set(d) - plan.required - plan.optional
    if extra:
        raise ProtocolError(f"unknown fields {sorted(extra)}")
    missing = plan.required - set(d)
    if missing:
        raise ProtocolError(f"missing fields {sorted(missing)}")
    head: dict[str, Any] = {"run": run}
    values: dict[str, Any] = {}
    if plan.sequenced:
        head["seq"] = _int(d["seq"], "seq")
        values["k"] = _int(d["k"], "k")
    for name, check, optional, default in plan.checks:
        values[name] = check(d[name], robot) if not optional or name in d else default
    if plan.body_attr is not None:
        msg = cls(**head, **{plan.body_attr: plan.body(**values)})
    else:
        msg = cls(**head, **values)
    for field, value, needed in plan.needs:
        if values[field] == value and values[needed] is None:
            raise ProtocolError(f"{field} {value!r} needs a {needed}")
    return msg


# --------------------------------------------------------------------------- compiled


#: The largest finite double: a ``number`` field's range, so that NaN and ±inf fail it.
_FLOAT_MAX: Final[float] = sys.float_info.max
_FINITE = Annotated[float, msgspec.Meta(ge=-_FLOAT_MAX, le=_FLOAT_MAX)]


def _fast_type(f: FieldSpec) -> Any:
    """The msgspec type accepting exactly the values :func:`_checker` accepts for ``f``,
    or None when it has none (``matrix`` and ``json-map`` fields, a gap in a range)."""
    w = f.wire
    t: Any
    if w.kind == "int":
        if w.minimum not in (0, -1):
            return None  # admitted: the minimum and [0, top], not one range
        top = INT_MAX if w.maximum is None else w.maximum
        t = Annotated[int, msgspec.Meta(ge=w.minimum, le=top)]
        if w.choices:
            t = Literal[tuple(c for c in w.choices if w.minimum <= c <= top)]  # type: ignore[valid-type]
    elif w.kind == "number":
        t = _FINITE
    elif w.kind == "str":
        limit = DEFAULT_STR_CHARS if w.limit is None else w.limit
        t = Annotated[str, msgspec.Meta(max_length=limit)]
        if w.choices:
            t = Literal[tuple(c for c in w.choices if len(c) <= limit)]  # type: ignore[valid-type]
    elif w.kind == "bool":
        t = bool
    elif w.kind == "vec":
        t = tuple[(_FINITE,) * len(w.parts)]  # type: ignore[misc]
    else:
        return None
    return t | None if f.nullable else t


@dataclass(frozen=True)
class _Compiled:
    """A message type's flat wire structs: its fields in wire order, header first.

    ``decoder`` (None if a field has no exact msgspec type) decodes into a struct whose
    field types and ranges are the declaration's; the rules across fields and against
    the key (run, robot, ``NEEDS``) are checked by :meth:`unpack`. ``packer`` is a struct
    of the same fields, untyped, for encoding.
    """

    cls: type
    plan: _Plan
    decoder: msgspec.msgpack.Decoder[Any] | None
    packer: type
    key_robot: tuple[str, ...]
    #: The body's wire values of a message (a tuple, in wire order; ``k`` first if
    #: sequenced), and of a decoded wire struct.
    values: Callable[[Any], tuple[Any, ...]]
    #: The message from ``(run, seq, values)`` (seq ignored if not sequenced).
    build: Callable[[str, int, tuple[Any, ...]], Any]

    def pack(self, msg: Any, body: Any) -> Any:
        if self.plan.sequenced:
            return self.packer(WIRE_SCHEMA, self.plan.type, msg.run, msg.seq, *self.values(body))
        return self.packer(WIRE_SCHEMA, self.plan.type, msg.run, *self.values(body))

    def unpack(self, wire: Any, run: str, robot: str | None) -> Any:
        """The message of a decoded wire struct, or None if it breaks a rule across
        fields (then the checked decoder names it)."""
        if wire.run != run:
            return None
        if robot is not None and any(getattr(wire, n) != robot for n in self.key_robot):
            return None
        for field, value, needed in self.plan.needs:
            if getattr(wire, field) == value and getattr(wire, needed) is None:
                return None
        return self.build(run, wire.seq if self.plan.sequenced else 0, self.values(wire))


def _compile(cls: type) -> _Compiled:
    plan = _PLANS[cls]
    header: list[tuple[str, Any]] = [
        ("schema", Literal[WIRE_SCHEMA]),
        ("type", Literal[plan.type]),  # type: ignore[valid-type]
        ("run", str),
    ]
    if plan.sequenced:
        counter = Annotated[int, msgspec.Meta(ge=0, le=INT_MAX)]
        header += [("seq", counter), ("k", counter)]
    specs = _body_fields(cls)
    types = [_fast_type(f) for f in specs]
    decoder = None
    if all(t is not None for t in types):
        fields: list[Any] = list(header)
        for f, t in zip(specs, types, strict=True):
            fields.append((f.name, t, f.default) if f.wire.optional else (f.name, t))
        # Optional fields carry defaults, so they must come last in a struct: keyword-only.
        wire = msgspec.defstruct(
            f"{cls.__name__}Wire", fields, kw_only=True, forbid_unknown_fields=True
        )
        decoder = msgspec.msgpack.Decoder(wire)
    names = [n for n, _ in header] + [f.name for f in specs]
    packer = msgspec.defstruct(f"{cls.__name__}Pack", names)
    key_robot = tuple(f.name for f in specs if f.wire.key_robot)
    body_names = (("k",) if plan.sequenced else ()) + plan.names
    values = operator.attrgetter(*body_names)
    if len(body_names) == 1:  # attrgetter of one name returns the value, not a tuple
        one = values
        values = lambda obj: (one(obj),)  # noqa: E731
    return _Compiled(cls, plan, decoder, packer, key_robot, values, _builder(cls, plan, body_names))


def _builder(cls: type, plan: _Plan, body_names: tuple[str, ...]) -> Any:
    """How :meth:`_Compiled.unpack` makes a message from its run, seq and wire values:
    positionally where the struct's fields are in wire order, else by keyword."""
    body: Any = plan.body
    if plan.body_attr is not None:
        if body.__struct_fields__ == body_names and cls.__struct_fields__[:2] == ("run", "seq"):
            return lambda run, seq, v: cls(run, seq, body(*v))
        attr = plan.body_attr
        return lambda run, seq, v: cls(
            run=run, seq=seq, **{attr: body(**dict(zip(body_names, v, strict=True)))}
        )
    head = ("run", "seq") if plan.sequenced else ("run",)
    if cls.__struct_fields__ == head + body_names:
        if plan.sequenced:
            return lambda run, seq, v: cls(run, seq, *v)
        return lambda run, seq, v: cls(run, *v)
    if plan.sequenced:
        return lambda run, seq, v: cls(run=run, seq=seq, **dict(zip(body_names, v, strict=True)))
    return lambda run, seq, v: cls(run=run, **dict(zip(body_names, v, strict=True)))


_COMPILED: Final[dict[type, _Compiled]] = {cls: _compile(cls) for cls in RECORD_TYPES.values()}
_ENCODER: Final = msgspec.msgpack.Encoder()


def _decoder(cls: type[M]) -> Callable[..., M]:
    def decode_one(payload: bytes, *, run: str, robot: str | None = None) -> M:
        return decode(cls, payload, run=run, robot=robot)

    decode_one.__name__ = f"decode_{cls.TYPE}"  # type: ignore[attr-defined]
    decode_one.__doc__ = f"Decode and validate a ``{cls.TYPE}`` payload (see :func:`decode`)."  # type: ignore[attr-defined]
    return decode_one


decode_meas = _decoder(MeasMsg)
decode_cmd = _decoder(CmdMsg)
decode_state = _decoder(StateMsg)
decode_gains = _decoder(GainsMsg)
decode_event = _decoder(EventMsg)
decode_scenario = _decoder(ScenarioMsg)
decode_fault = _decoder(FaultMsg)
decode_fault_ctl = _decoder(FaultCtlMsg)
