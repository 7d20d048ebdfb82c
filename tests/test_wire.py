"""The wire format (protocol/wire.py) and the key layout (protocol/keys.py).

Pure unit tests: no bus, no process. They pin what docs/protocol.md promises: every
message survives encode/decode bit for bit, and every invalid payload is refused with a
:class:`ProtocolError` whose message says why.
"""

from __future__ import annotations

import copy
import math
import random
import re
import struct
from collections.abc import Callable, Iterator
from typing import Any

import msgpack
import msgspec
import pytest
import zenoh

from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import (
    PREFIX,
    RUN_ID_PATTERN,
    SCENARIO_ANY_RUN,
    KeyLayoutError,
    RunKeys,
    check_run_id,
)
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.wire import (
    MAX_PAYLOAD_BYTES,
    WIRE_SCHEMA,
    CmdMsg,
    EventMsg,
    FaultCtlMsg,
    FaultMsg,
    GainsMsg,
    MeasMsg,
    ProtocolError,
    ScenarioMsg,
    StateMsg,
    decode_cmd,
    decode_event,
    decode_fault,
    decode_fault_ctl,
    decode_gains,
    decode_meas,
    decode_scenario,
    decode_state,
    encode,
    peek_type,
)

RUN = "run-1"
ROBOT = "f1"
I63 = 1 << 63

# --------------------------------------------------------------------------- samples


def _meas() -> MeasMsg:
    return MeasMsg(
        run=RUN,
        seq=3,
        meas=Measurement(k=7, robot=ROBOT, pos=(1.5, -2.25), vel=(0.125, -0.5), theta=0.3, v=1.1),
    )


def _cmd() -> CmdMsg:
    return CmdMsg(
        run=RUN,
        seq=4,
        cmd=Command(k=7, robot=ROBOT, a=0.75, omega=-0.2, u=(0.1, 0.2), u_fb=(-0.3, 0.4)),
    )


def _state() -> StateMsg:
    return StateMsg(
        run=RUN,
        seq=5,
        k=7,
        robot=ROBOT,
        x=1.0,
        y=2.0,
        theta=-3.0,
        v=0.5,
        applied=(0.25, -0.125),
        requested=(2.5, -0.125),
    )


def _gains() -> GainsMsg:
    return GainsMsg(
        run=RUN,
        seq=0,
        k=0,
        robot=ROBOT,
        method="noise",
        K=((-1.0, 0.0, -2.0, 0.0), (0.0, -1.0, 0.0, -2.0)),
        P=tuple(tuple(float(i == j) + 0.01 * (i + j) for j in range(4)) for i in range(4)),
        certificate={
            "certified": True,
            "alpha": 0.04,
            "noise_bound": None,
            "margins": {"decay": 1e-7, "noise": 2.5e-3},
            "message": "ok",
            "list": [1, 2.5, "x", None],
        },
        startup_s=0.75,
    )


def _event() -> EventMsg:
    return EventMsg(run=RUN, seq=2, k=11, kind="agent_lost", robot=ROBOT, detail="gone")


def _scenario() -> ScenarioMsg:
    return ScenarioMsg(
        run=RUN,
        seq=1,
        k=0,
        text='name = "x"\n[sim]\ndt = 0.01\n# ünïcödé\n',
        source="scenarios/x.toml",
        seed=7,
        noise_free=False,
    )


def _fault() -> FaultMsg:
    return FaultMsg(
        run=RUN,
        seq=4,
        k=12,
        link=f"cmd/{ROBOT}",
        fault="drop",
        action="dropped",
        msg_k=12,
        detail="",
    )


def _fault_ctl() -> FaultCtlMsg:
    return FaultCtlMsg(
        run=RUN,
        seq=0,
        k=0,
        op="add",
        spec={"link": "cmd", "robot": ROBOT, "kind": "drop", "p": 0.3},
        robot=None,
        link=None,
    )


SAMPLES: dict[str, Callable[[], Any]] = {
    "meas": _meas,
    "cmd": _cmd,
    "state": _state,
    "gains": _gains,
    "event": _event,
    "scenario": _scenario,
    "fault": _fault,
    "fault_ctl": _fault_ctl,
}
TYPES = tuple(SAMPLES)
WITH_ROBOT = ("meas", "cmd", "state", "gains")

_DECODERS: dict[str, Callable[..., Any]] = {
    "meas": decode_meas,
    "cmd": decode_cmd,
    "state": decode_state,
    "gains": decode_gains,
    "event": decode_event,
    "scenario": decode_scenario,
    "fault": decode_fault,
    "fault_ctl": decode_fault_ctl,
}

HEADER = frozenset({"schema", "type", "run", "seq", "k"})
FIELDS: dict[str, frozenset[str]] = {
    "meas": HEADER | {"robot", "pos", "vel", "theta", "v", "lead_k"},
    "cmd": HEADER | {"robot", "a", "omega", "u", "u_fb", "lead_k"},
    "state": HEADER
    | {"robot", "x", "y", "theta", "v", "applied", "requested", "fallback", "age", "tainted"},
    "gains": HEADER | {"robot", "method", "K", "P", "certificate", "startup_s", "law"},
    "event": HEADER | {"kind", "robot", "detail"},
    "scenario": HEADER | {"text", "source", "seed", "noise_free"},
    "fault": HEADER | {"link", "fault", "action", "msg_k", "detail"},
    "fault_ctl": HEADER | {"op", "spec", "robot", "link", "name"},
}

Path = tuple[Any, ...]

#: Every float-valued position of each message, as a path into the msgpack map.
FLOAT_PATHS: dict[str, list[Path]] = {
    "meas": [("theta",), ("v",), ("pos", 0), ("pos", 1), ("vel", 0), ("vel", 1)],
    "cmd": [("a",), ("omega",), ("u", 0), ("u", 1), ("u_fb", 0), ("u_fb", 1)],
    "state": [("x",), ("y",), ("theta",), ("v",)]
    + [(f, i) for f in ("applied", "requested") for i in (0, 1)],
    "gains": [("startup_s",)]
    + [("K", i, j) for i in range(2) for j in range(4)]
    + [("P", i, j) for i in range(4) for j in range(4)],
}
#: Integer fields (all in [0, 2^63)).
INT_PATHS: dict[str, list[Path]] = {t: [("seq",), ("k",)] for t in TYPES}
INT_PATHS["scenario"].append(("seed",))
INT_PATHS["fault"].append(("msg_k",))


SPECIAL_FLOATS = (
    0.0,
    -0.0,
    5e-324,  # smallest subnormal
    -5e-324,
    2.225073858507201e-308,  # largest subnormal
    2.2250738585072014e-308,  # smallest normal
    1.7976931348623157e308,  # largest finite
    -1.7976931348623157e308,
    1e300,
    -1e-300,
    math.pi,
    0.1,
    -1.0 / 3.0,
    float(1 << 63),
    9007199254740993.0,  # 2^53 + 1 rounds to 2^53: a float, not an int, on the wire
)

# --------------------------------------------------------------------------- helpers


def decode(kind: str, payload: bytes, *, run: str = RUN, robot: str | None = ROBOT) -> Any:
    """Decode with the decoder of ``kind``, passing ``robot`` where the decoder takes one."""
    if kind in WITH_ROBOT:
        return _DECODERS[kind](payload, run=run, robot=robot)
    return _DECODERS[kind](payload, run=run)


def raw(kind: str) -> dict[str, Any]:
    """The msgpack map of the sample of ``kind``, as plain Python data."""
    return msgpack.unpackb(encode(SAMPLES[kind]()), raw=False)


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def with_value(kind: str, path: Path, value: Any) -> bytes:
    """The sample of ``kind`` with the value at ``path`` replaced."""
    d = copy.deepcopy(raw(kind))
    target = d
    for step in path[:-1]:
        target = target[step]
    target[path[-1]] = value
    return pack(d)


def label(path: Path) -> str:
    """How decode names the value at ``path``: ``theta``, ``pos[0]``, ``K[1][2]``."""
    return str(path[0]) + "".join(f"[{i}]" for i in path[1:])


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def floats(obj: Any) -> Iterator[float]:
    """Every float in a message (structs, tuples, lists, maps), in a fixed order."""
    if isinstance(obj, float):
        yield obj
    elif isinstance(obj, msgspec.Struct):
        for name in obj.__struct_fields__:
            yield from floats(getattr(obj, name))
    elif isinstance(obj, (tuple, list)):
        for x in obj:
            yield from floats(x)
    elif isinstance(obj, dict):
        for key in sorted(obj):
            yield from floats(obj[key])


def assert_round_trip(msg: Any, kind: str) -> Any:
    """encode → decode gives an equal message with bit-identical floats; return it."""
    payload = encode(msg)
    back = decode(kind, payload)
    assert back == msg
    assert type(back) is type(msg)
    assert [bits(x) for x in floats(back)] == [bits(x) for x in floats(msg)]
    assert encode(back) == payload
    return back


def _fill_floats(msg: Any, values: Iterator[float]) -> Any:
    """``msg`` with every float replaced by the next of ``values``."""
    if isinstance(msg, float):
        return next(values)
    if isinstance(msg, msgspec.Struct):
        changes = {name: _fill_floats(getattr(msg, name), values) for name in msg.__struct_fields__}
        return msgspec.structs.replace(msg, **changes)
    if isinstance(msg, tuple):
        return tuple(_fill_floats(x, values) for x in msg)
    return msg


def _random_finite(rng: random.Random) -> float:
    while True:
        (x,) = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))
        if math.isfinite(x):
            return x


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("kind", TYPES)
def test_round_trip_of_every_type(kind: str) -> None:
    assert_round_trip(SAMPLES[kind](), kind)


@pytest.mark.parametrize("kind", TYPES)
def test_encoding_is_a_map_with_exactly_the_documented_fields(kind: str) -> None:
    d = raw(kind)
    assert set(d) == FIELDS[kind]
    assert d["schema"] == WIRE_SCHEMA == 1
    assert d["type"] == kind
    assert d["run"] == RUN
    assert peek_type(encode(SAMPLES[kind]())) == kind


def test_floats_are_float64_on_the_wire() -> None:
    payload = encode(_meas())
    # msgpack "float 64" is 0xcb followed by the 8 big-endian bytes of the double
    assert b"\xcb" + struct.pack(">d", 0.3) in payload
    assert b"\xca" not in payload  # no float 32


@pytest.mark.parametrize("kind", ["meas", "cmd", "state", "gains"])
@pytest.mark.parametrize("value", SPECIAL_FLOATS, ids=repr)
def test_special_floats_survive_bit_for_bit_in_every_field(kind: str, value: float) -> None:
    msg = _fill_floats(SAMPLES[kind](), iter(lambda: value, None))
    back = assert_round_trip(msg, kind)
    if kind == "gains":
        back = msgspec.structs.replace(back, certificate={})  # _fill_floats leaves it alone
    assert all(bits(x) == bits(value) for x in floats(back))


def test_negative_zero_keeps_its_sign() -> None:
    # dataclass equality says 0.0 == -0.0, so check the sign bit explicitly
    msg = _fill_floats(_cmd(), iter(lambda: -0.0, None))
    back = decode_cmd(encode(msg), run=RUN, robot=ROBOT)
    for x in (back.cmd.a, back.cmd.omega, *back.cmd.u, *back.cmd.u_fb):
        assert math.copysign(1.0, x) == -1.0


@pytest.mark.parametrize("kind", ["meas", "cmd", "state", "gains"])
def test_random_finite_floats_round_trip(kind: str) -> None:
    rng = random.Random(f"wire-{kind}")
    for _ in range(100):
        msg = _fill_floats(SAMPLES[kind](), iter(lambda: _random_finite(rng), None))
        assert_round_trip(msg, kind)


@pytest.mark.parametrize("kind", TYPES)
@pytest.mark.parametrize("n", [0, 1, 255, 2**32, I63 - 1])
def test_integer_bounds_round_trip(kind: str, n: int) -> None:
    msg = SAMPLES[kind]()
    if kind == "meas":
        msg = msgspec.structs.replace(msg, seq=n, meas=msgspec.structs.replace(msg.meas, k=n))
    elif kind == "cmd":
        msg = msgspec.structs.replace(msg, seq=n, cmd=msgspec.structs.replace(msg.cmd, k=n))
    else:
        msg = msgspec.structs.replace(msg, seq=n, k=n)
    back = assert_round_trip(msg, kind)
    assert back.seq == n and back.k == n


def test_optional_fields_round_trip() -> None:
    final = msgspec.structs.replace(_state(), applied=None, requested=None)
    assert assert_round_trip(final, "state").applied is None
    run_wide = msgspec.structs.replace(_event(), robot=None)
    assert assert_round_trip(run_wide, "event").robot is None
    file_seed = msgspec.structs.replace(_scenario(), seed=None, noise_free=True)
    back = assert_round_trip(file_seed, "scenario")
    assert back.seed is None and back.noise_free is True
    assert assert_round_trip(
        msgspec.structs.replace(_scenario(), seed=I63 - 1), "scenario"
    ).seed == (I63 - 1)


def test_strings_at_their_limits_round_trip() -> None:
    # limits count characters, not bytes
    assert_round_trip(msgspec.structs.replace(_event(), robot="r" * 64, kind="k" * 64), "event")
    assert_round_trip(msgspec.structs.replace(_event(), detail="é" * 4096), "event")
    assert_round_trip(msgspec.structs.replace(_gains(), method="m" * 32), "gains")
    assert_round_trip(msgspec.structs.replace(_scenario(), source="s" * 4096, text=""), "scenario")


def test_integers_in_float_fields_decode_as_floats() -> None:
    back = decode_meas(with_value("meas", ("theta",), 3), run=RUN)
    assert back.meas.theta == 3.0 and type(back.meas.theta) is float
    back = decode_meas(with_value("meas", ("pos", 1), -(1 << 63)), run=RUN)
    assert back.meas.pos[1] == -(2.0**63)


def test_float32_on_the_wire_is_accepted_as_its_double_value() -> None:
    payload = msgpack.Packer(use_single_float=True, use_bin_type=True).pack(raw("meas"))
    assert b"\xca" in payload
    back = decode_meas(payload, run=RUN)
    assert back.meas.pos == (1.5, -2.25)  # exactly representable in float32
    assert back.meas.theta == struct.unpack("<f", struct.pack("<f", 0.3))[0]


def test_robot_is_optional_for_decoders_that_check_it() -> None:
    for kind in WITH_ROBOT:
        assert decode(kind, encode(SAMPLES[kind]()), robot=None) == SAMPLES[kind]()


def test_k_property_of_meas_and_cmd() -> None:
    assert _meas().k == 7 and _cmd().k == 7


# --------------------------------------------------------------------------- rejections


def test_protocol_error_is_a_platoon_value_error() -> None:
    assert issubclass(ProtocolError, PlatoonError)
    assert issubclass(ProtocolError, ValueError)


@pytest.mark.parametrize("kind", TYPES)
def test_random_bytes_are_rejected(kind: str) -> None:
    rng = random.Random(f"garbage-{kind}")
    for _ in range(300):
        payload = rng.randbytes(rng.randrange(0, 200))
        with pytest.raises(
            ProtocolError,
            match=r"^(not msgpack: |expected a map|map keys must be strings$|schema )",
        ):
            decode(kind, payload)


@pytest.mark.parametrize("kind", TYPES)
def test_every_truncation_is_rejected(kind: str) -> None:
    payload = encode(SAMPLES[kind]())
    for cut in range(len(payload)):
        with pytest.raises(ProtocolError, match=r"^not msgpack: "):
            decode(kind, payload[:cut])


@pytest.mark.parametrize("kind", TYPES)
def test_trailing_bytes_are_rejected(kind: str) -> None:
    with pytest.raises(ProtocolError, match=r"^not msgpack: ExtraData"):
        decode(kind, encode(SAMPLES[kind]()) + b"\xc0")


@pytest.mark.parametrize("kind", TYPES)
@pytest.mark.parametrize(
    ("value", "name"),
    [([1, 2], "list"), (1, "int"), (1.5, "float"), ("meas", "str"), (None, "NoneType"),
     (b"\x80", "bytes"), (True, "bool")],
)  # fmt: skip
def test_non_map_is_rejected(kind: str, value: Any, name: str) -> None:
    with pytest.raises(ProtocolError, match=rf"^expected a map, got {name}$"):
        decode(kind, pack(value))


def test_invalid_utf8_string_is_rejected() -> None:
    payload = encode(_meas()).replace(b"\xa2f1", b"\xa2\xff\xfe")
    with pytest.raises(ProtocolError, match=r"^not msgpack: UnicodeDecodeError"):
        decode_meas(payload, run=RUN)


def test_deep_nesting_is_rejected() -> None:
    with pytest.raises(ProtocolError, match=r"^not msgpack: StackError"):
        decode_gains(b"\x91" * 100_000 + b"\xc0", run=RUN)


@pytest.mark.parametrize("kind", TYPES)
@pytest.mark.parametrize("schema", [0, 2, -1, "1", None, 1.5, [1]])
def test_wrong_schema_is_rejected(kind: str, schema: Any) -> None:
    with pytest.raises(ProtocolError, match=rf"^schema {re.escape(repr(schema))}, expected 1$"):
        decode(kind, with_value(kind, ("schema",), schema))


@pytest.mark.parametrize("kind", TYPES)
def test_missing_schema_is_rejected(kind: str) -> None:
    d = raw(kind)
    del d["schema"]
    with pytest.raises(ProtocolError, match=r"^schema None, expected 1$"):
        decode(kind, pack(d))


@pytest.mark.parametrize("schema", [True, 1.0])
def test_schema_must_be_the_integer_1(schema: Any) -> None:
    with pytest.raises(ProtocolError, match=r"^schema "):
        decode_meas(with_value("meas", ("schema",), schema), run=RUN)


@pytest.mark.parametrize("sent", TYPES)
@pytest.mark.parametrize("expected", TYPES)
def test_wrong_type_for_the_key_is_rejected(sent: str, expected: str) -> None:
    payload = encode(SAMPLES[sent]())
    if sent == expected:
        decode(expected, payload)
        return
    with pytest.raises(ProtocolError, match=rf"^type '{sent}' on a '{expected}' key$"):
        decode(expected, payload)


@pytest.mark.parametrize("kind", TYPES)
@pytest.mark.parametrize("value", [None, "MEAS", 1])
def test_bad_type_field_is_rejected(kind: str, value: Any) -> None:
    with pytest.raises(ProtocolError, match=rf"^type {re.escape(repr(value))} on a '{kind}' key$"):
        decode(kind, with_value(kind, ("type",), value))


@pytest.mark.parametrize("kind", TYPES)
def test_wrong_run_is_rejected(kind: str) -> None:
    with pytest.raises(ProtocolError, match=rf"^run '{RUN}', expected 'other'$"):
        decode(kind, encode(SAMPLES[kind]()), run="other")
    with pytest.raises(ProtocolError, match=r"^run None, expected"):
        d = raw(kind)
        del d["run"]
        decode(kind, pack(d))


@pytest.mark.parametrize("kind", WITH_ROBOT)
def test_wrong_robot_is_rejected(kind: str) -> None:
    with pytest.raises(ProtocolError, match=rf"^robot '{ROBOT}' on the key of robot 'f2'$"):
        decode(kind, encode(SAMPLES[kind]()), robot="f2")


#: Fields added after the first logs were written (with faults, with the verdict's law
#: conformance); absent in older logs, so optional on the wire.
OPTIONAL = {
    "state": frozenset({"fallback", "age", "tainted"}),
    "meas": frozenset({"lead_k"}),
    "cmd": frozenset({"lead_k"}),
    "gains": frozenset({"law"}),
    "fault_ctl": frozenset({"name"}),
}


def _all_fields() -> list[tuple[str, str]]:
    return [
        (kind, name)
        for kind in TYPES
        for name in sorted(FIELDS[kind])
        if name not in OPTIONAL.get(kind, ())
    ]


def test_state_age_is_minus_one_while_braking_and_never_below() -> None:
    d = raw("state")
    d["age"] = -1
    assert decode("state", pack(d)).age == -1
    for bad in (-2, 1.0, True, "1", 1 << 63):
        d["age"] = bad
        with pytest.raises(ProtocolError, match=r"^age must be an integer"):
            decode("state", pack(d))


def test_optional_state_fields_default_when_absent() -> None:
    d = raw("state")
    for name in OPTIONAL["state"]:
        del d[name]
    msg = decode("state", pack(d))
    assert (msg.fallback, msg.age, msg.tainted) == (0, 0, False)


def test_a_measurement_without_lead_k_has_none() -> None:
    d = raw("meas")
    del d["lead_k"]
    assert decode("meas", pack(d)).meas.lead_k == -1
    for bad in (-2, 1.5, True):
        d["lead_k"] = bad
        with pytest.raises(ProtocolError, match=r"^lead_k must be an integer"):
            decode("meas", pack(d))


def test_a_fault_request_without_a_name_decodes_and_a_remove_needs_one() -> None:
    d = raw("fault_ctl")
    del d["name"]  # a request from before named faults
    assert decode("fault_ctl", pack(d)).name is None
    d.update(op="remove", spec=None)
    with pytest.raises(ProtocolError, match=r"^op 'remove' needs a name$"):
        decode("fault_ctl", pack(d))
    d["name"] = "lossy"
    assert decode("fault_ctl", pack(d)).name == "lossy"
    for bad in (3, "x" * 129):
        d["name"] = bad
        with pytest.raises(ProtocolError, match=r"^name must be a string of at most 128"):
            decode("fault_ctl", pack(d))


@pytest.mark.parametrize(("kind", "name"), _all_fields())
def test_missing_field_is_rejected(kind: str, name: str) -> None:
    d = raw(kind)
    del d[name]
    # schema, type and run are checked before the field set
    match = {
        "schema": r"^schema None, expected 1$",
        "type": rf"^type None on a '{kind}' key$",
        "run": rf"^run None, expected '{RUN}'$",
    }.get(name, rf"^missing fields \['{name}'\]$")
    with pytest.raises(ProtocolError, match=match):
        decode(kind, pack(d))


@pytest.mark.parametrize("kind", TYPES)
def test_extra_fields_are_rejected(kind: str) -> None:
    d = raw(kind)
    d["extra"] = 1
    with pytest.raises(ProtocolError, match=r"^unknown fields \['extra'\]$"):
        decode(kind, pack(d))
    d["also"] = None
    with pytest.raises(ProtocolError, match=r"^unknown fields \['also', 'extra'\]$"):
        decode(kind, pack(d))


@pytest.mark.parametrize("kind", TYPES)
def test_extra_checked_before_missing(kind: str) -> None:
    d = raw(kind)
    del d["k"]
    d["kk"] = 1
    with pytest.raises(ProtocolError, match=r"^unknown fields \['kk'\]$"):
        decode(kind, pack(d))


def _float_cases() -> list[tuple[str, Path]]:
    return [(kind, path) for kind, paths in FLOAT_PATHS.items() for path in paths]


def _case_id(x: Any) -> str:
    return label(x) if isinstance(x, tuple) else str(x)


NON_NUMBERS = [
    ("1.0", "str"),
    (True, "bool"),
    (False, "bool"),
    (None, "NoneType"),
    ([1.0], "list"),
    ({"x": 1.0}, "dict"),
    (b"\x00" * 8, "bytes"),
    (msgpack.ExtType(5, b"x"), "ExtType"),
    (msgpack.Timestamp(1, 0), "Timestamp"),
]


@pytest.mark.parametrize(("kind", "path"), _float_cases(), ids=_case_id)
def test_non_number_in_a_float_field_is_rejected(kind: str, path: Path) -> None:
    for value, name in NON_NUMBERS:
        pattern = rf"^{re.escape(label(path))} must be a number, got {name}$"
        with pytest.raises(ProtocolError, match=pattern):
            decode(kind, with_value(kind, path, value))


@pytest.mark.parametrize(("kind", "path"), _float_cases(), ids=_case_id)
def test_non_finite_float_is_rejected(kind: str, path: Path) -> None:
    for value in (math.nan, math.inf, -math.inf):
        for single in (False, True):  # float 64 and float 32 on the wire
            d = copy.deepcopy(raw(kind))
            target = d
            for step in path[:-1]:
                target = target[step]
            target[path[-1]] = value
            payload = msgpack.Packer(use_single_float=single, use_bin_type=True).pack(d)
            pattern = rf"^{re.escape(label(path))} must be finite, got {re.escape(str(value))}$"
            with pytest.raises(ProtocolError, match=pattern):
                decode(kind, payload)


def test_non_finite_values_are_rejected_for_every_bit_pattern_of_nan() -> None:
    # signalling NaN and a NaN with payload bits, as another language might send them
    for pattern in (0x7FF0000000000001, 0xFFF8000000000000, 0x7FFFFFFFFFFFFFFF):
        payload = encode(_cmd()).replace(
            b"\xcb" + struct.pack(">d", 0.75), b"\xcb" + pattern.to_bytes(8, "big")
        )
        with pytest.raises(ProtocolError, match=r"^a must be finite, got nan$"):
            decode_cmd(payload, run=RUN)


def _int_cases() -> list[tuple[str, Path]]:
    return [(kind, path) for kind, paths in INT_PATHS.items() for path in paths]


BAD_INTEGERS = [-1, -(1 << 63), I63, I63 + 1, (1 << 64) - 1, 3.0, 0.5, True, False, "7", [7]]


@pytest.mark.parametrize(("kind", "path"), _int_cases(), ids=_case_id)
def test_bad_integer_is_rejected(kind: str, path: Path) -> None:
    for value in [*BAD_INTEGERS, math.nan]:
        pattern = rf"^{path[0]} must be an integer in \[0, 2\^63\), got {re.escape(repr(value))}$"
        with pytest.raises(ProtocolError, match=pattern):
            decode(kind, with_value(kind, path, value))


VECTORS = [
    ("meas", "pos"),
    ("meas", "vel"),
    ("cmd", "u"),
    ("cmd", "u_fb"),
    ("state", "applied"),
    ("state", "requested"),
]


@pytest.mark.parametrize(("kind", "name"), VECTORS)
@pytest.mark.parametrize(
    "value", [[], [1.0], [1.0, 2.0, 3.0], "ab", {"0": 1.0, "1": 2.0}, 1.0, b"ab"], ids=repr
)
def test_wrong_vector_is_rejected(kind: str, name: str, value: Any) -> None:
    with pytest.raises(ProtocolError, match=rf"^{name} must be a list of 2 numbers$"):
        decode(kind, with_value(kind, (name,), value))


@pytest.mark.parametrize(("kind", "name"), VECTORS[:4])
def test_null_vector_is_rejected_outside_state(kind: str, name: str) -> None:
    with pytest.raises(ProtocolError, match=rf"^{name} must be a list of 2 numbers$"):
        decode(kind, with_value(kind, (name,), None))


def _matrix(rows: int, cols: int) -> list[list[float]]:
    return [[0.5] * cols for _ in range(rows)]


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("K", []),
        ("K", _matrix(4, 2)),
        ("K", _matrix(2, 3)),
        ("K", _matrix(2, 5)),
        ("K", _matrix(3, 4)),
        ("K", _matrix(1, 4)),
        ("K", [[0.5] * 4, [0.5] * 3]),
        ("K", [0.5] * 8),
        ("K", "K"),
        ("K", None),
        ("P", _matrix(4, 3)),
        ("P", _matrix(3, 4)),
        ("P", _matrix(2, 4)),
        ("P", _matrix(5, 4)),
        ("P", [0.5] * 16),
        ("P", [[0.5] * 4] * 3 + [[0.5] * 5]),
        ("P", {"0": [0.5] * 4}),
    ],
)
def test_wrong_matrix_shape_is_rejected(name: str, value: Any) -> None:
    shape = "2x4" if name == "K" else "4x4"
    with pytest.raises(ProtocolError, match=rf"^{name} must be a {shape} list of lists$"):
        decode_gains(with_value("gains", (name,), value), run=RUN)


@pytest.mark.parametrize(
    ("kind", "name", "limit"),
    [
        ("meas", "robot", 64),
        ("cmd", "robot", 64),
        ("state", "robot", 64),
        ("gains", "robot", 64),
        ("gains", "method", 32),
        ("event", "kind", 64),
        ("event", "robot", 64),
        ("event", "detail", 4096),
        ("scenario", "source", 4096),
    ],
)
@pytest.mark.parametrize("value_of", [lambda n: "x" * (n + 1), lambda n: 5, lambda n: b"x"])
def test_bad_string_is_rejected(
    kind: str, name: str, limit: int, value_of: Callable[[int], Any]
) -> None:
    pattern = rf"^{name} must be a string of at most {limit} characters$"
    with pytest.raises(ProtocolError, match=pattern):
        decode(kind, with_value(kind, (name,), value_of(limit)), robot=None)


def test_scenario_text_must_be_a_string() -> None:
    pattern = rf"^text must be a string of at most {MAX_PAYLOAD_BYTES} characters$"
    with pytest.raises(ProtocolError, match=pattern):
        decode_scenario(with_value("scenario", ("text",), b"name = 'x'"), run=RUN)


@pytest.mark.parametrize("value", [1, 0, None, "true"], ids=repr)
def test_noise_free_must_be_a_boolean(value: Any) -> None:
    with pytest.raises(ProtocolError, match=r"^noise_free must be a boolean, got "):
        decode_scenario(with_value("scenario", ("noise_free",), value), run=RUN)


@pytest.mark.parametrize("value", [None, [], "cert", 1], ids=repr)
def test_certificate_must_be_a_map(value: Any) -> None:
    with pytest.raises(ProtocolError, match=r"^certificate must be a map$"):
        decode_gains(with_value("gains", ("certificate",), value), run=RUN)


@pytest.mark.parametrize("kind", TYPES)
def test_oversized_payload_is_rejected_before_decoding(kind: str) -> None:
    n = MAX_PAYLOAD_BYTES + 1
    with pytest.raises(ProtocolError, match=rf"^payload of {n} bytes exceeds {MAX_PAYLOAD_BYTES}$"):
        decode(kind, b"\xc1" * n)  # 0xc1 is never valid msgpack: the size check comes first


def test_scenario_at_exactly_the_size_limit_is_accepted_and_one_more_byte_is_not() -> None:
    def payload(text_len: int) -> bytes:
        return encode(msgspec.structs.replace(_scenario(), text="t" * text_len))

    overhead = len(payload(1 << 17)) - (1 << 17)  # str 32 header from 65536 characters on
    at_limit = payload(MAX_PAYLOAD_BYTES - overhead)
    assert len(at_limit) == MAX_PAYLOAD_BYTES
    assert len(decode_scenario(at_limit, run=RUN).text) == MAX_PAYLOAD_BYTES - overhead
    over = payload(MAX_PAYLOAD_BYTES - overhead + 1)
    with pytest.raises(ProtocolError, match=r"exceeds"):
        decode_scenario(over, run=RUN)


@pytest.mark.parametrize("kind", TYPES)
@pytest.mark.parametrize(
    ("key", "name"),
    [(1, "int"), (-1, "int"), (None, "NoneType"), (1.5, "float"), (True, "bool"), ((1, 2), "list")],
    ids=repr,
)
def test_non_string_map_keys_are_rejected(kind: str, key: Any, name: str) -> None:
    d: dict[Any, Any] = raw(kind)
    d[key] = 0
    with pytest.raises(ProtocolError, match=rf"^not msgpack: ValueError: {name} is not allowed"):
        decode(kind, pack(d))


def test_non_string_keys_in_nested_maps_are_rejected() -> None:
    with pytest.raises(ProtocolError, match=r"^not msgpack: ValueError: int is not allowed"):
        decode_gains(with_value("gains", ("certificate",), {1: "x"}), run=RUN)


@pytest.mark.parametrize("kind", TYPES)
def test_binary_top_level_keys_are_rejected(kind: str) -> None:
    # msgpack "bin" keys pass strict_map_key; the decoder refuses them in the message map
    d: dict[Any, Any] = raw(kind)
    d[b"k"] = d.pop("k")
    with pytest.raises(ProtocolError, match=r"^map keys must be strings$"):
        decode(kind, pack(d))


def test_mixed_binary_and_string_unknown_keys_are_a_protocol_error() -> None:
    d: dict[Any, Any] = raw("cmd")
    d[b"x"] = 1
    d["y"] = 2
    with pytest.raises(ProtocolError, match=r"^map keys must be strings$"):
        decode_cmd(pack(d), run=RUN)


@pytest.mark.parametrize(
    ("cert", "reason"),
    [
        ({"x": math.nan}, r"^certificate\.x must be finite"),
        ({"nested": {"deep": [math.inf]}}, r"^certificate\.nested\.deep\[0\] must be finite"),
        ({"b": b"\x00"}, r"^certificate\.b holds a bytes"),
        ({b"bin-key": 1}, r"^certificate map keys must be strings"),
        ([1, 2], r"^certificate must be a map"),
        ({"a": {"a": {"a": {"a": {"a": {"a": {"a": {"a": {"a": 1}}}}}}}}}, r"nested deeper"),
    ],
)
def test_certificate_must_be_json_data(cert: Any, reason: str) -> None:
    # The world writes certificates into world.json: they must be strict JSON data.
    with pytest.raises(ProtocolError, match=reason):
        decode_gains(with_value("gains", ("certificate",), cert), run=RUN)


def test_certificate_json_data_round_trips() -> None:
    cert = {"certified": True, "n": 3, "x": 1.5, "s": "ok", "none": None, "l": [[1.0, -2.0]]}
    back = decode_gains(with_value("gains", ("certificate",), cert), run=RUN)
    assert back.certificate == cert


def test_first_invalid_field_in_decode_order_is_reported() -> None:
    d = raw("meas")
    d["v"] = math.nan
    d["pos"] = [1.0]
    d["k"] = -1
    with pytest.raises(ProtocolError, match=r"^k must be"):
        decode_meas(pack(d), run=RUN)


# --------------------------------------------------------------------------- peek_type


def test_peek_type() -> None:
    for kind in TYPES:
        assert peek_type(encode(SAMPLES[kind]())) == kind
    assert peek_type(b"") is None
    assert peek_type(b"\xc1") is None
    assert peek_type(pack([1, 2])) is None
    assert peek_type(pack({"type": 5})) is None
    assert peek_type(pack({"schema": 9, "type": "anything"})) == "anything"
    assert peek_type(pack({1: "x"})) is None


# --------------------------------------------------------------------------- keys


def test_run_keys_strings() -> None:
    k = RunKeys("r1")
    assert PREFIX == "platoon"
    assert k.root == "platoon/r1"
    assert k.everything == "platoon/r1/**"
    assert k.meas("f1") == "platoon/r1/meas/f1"
    assert k.cmd("f1") == "platoon/r1/cmd/f1"
    assert k.cmd_all == "platoon/r1/cmd/*"
    assert k.state("f1") == "platoon/r1/state/f1"
    assert k.gains("f1") == "platoon/r1/agent/f1/gains"
    assert k.gains_all == "platoon/r1/agent/*/gains"
    assert k.events == "platoon/r1/events"
    assert k.scenario == "platoon/r1/scenario"
    assert k.alive_world == "platoon/r1/alive/world"
    assert k.alive_agent("f1") == "platoon/r1/alive/agent/f1"
    assert k.alive_agents == "platoon/r1/alive/agent/*"
    assert SCENARIO_ANY_RUN == "platoon/*/scenario"


@pytest.mark.parametrize("robot", ["leader", "f1", "a", "x" * 64, "A-b_9"])
def test_robot_ids_come_back_from_keys(robot: str) -> None:
    k = RunKeys("run_2-x")
    for key in (k.meas(robot), k.cmd(robot), k.state(robot), k.alive_agent(robot)):
        assert k.last_segment(key) == robot
    assert k.gains_robot(k.gains(robot)) == robot


def test_wildcards_match_the_keys_they_stand_for() -> None:
    k = RunKeys("r1")
    other = RunKeys("r2")

    def includes(wild: str, key: str) -> bool:
        return zenoh.KeyExpr(wild).includes(zenoh.KeyExpr(key))

    assert includes(k.cmd_all, k.cmd("f1")) and not includes(k.cmd_all, k.meas("f1"))
    assert includes(k.gains_all, k.gains("leader"))
    assert not includes(k.gains_all, k.alive_agent("leader"))
    assert includes(k.alive_agents, k.alive_agent("f2"))
    assert not includes(k.alive_agents, k.alive_world)
    assert includes(SCENARIO_ANY_RUN, k.scenario) and includes(SCENARIO_ANY_RUN, other.scenario)
    assert not includes(k.cmd_all, other.cmd("f1"))
    for key in (k.meas("a"), k.state("a"), k.gains("a"), k.events, k.alive_world, k.scenario):
        assert includes(k.everything, key)
        assert not includes(other.everything, key)


@pytest.mark.parametrize(
    "run", ["a", "x" * 64, "A-z_0-9", "paper-formation-case2-0350bc", "-", "_"]
)
def test_valid_run_ids(run: str) -> None:
    assert check_run_id(run) == run
    assert RunKeys(run).run == run


@pytest.mark.parametrize(
    "run",
    ["a/b", "", "x" * 65, "*", "**", "$*", "a b", "a.b", "é", "a?b", "a#b", "a\nb", "/a", "a/",
     "\nabc", None, 5, b"abc"],
    ids=repr,
)  # fmt: skip
def test_bad_run_ids_are_rejected(run: Any) -> None:
    with pytest.raises(KeyLayoutError, match=r"must match"):
        check_run_id(run)
    with pytest.raises(KeyLayoutError):
        RunKeys(run)


def test_key_layout_error_is_a_platoon_value_error() -> None:
    assert issubclass(KeyLayoutError, PlatoonError)
    assert issubclass(KeyLayoutError, ValueError)
    assert RUN_ID_PATTERN == r"^[A-Za-z0-9_-]{1,64}$"


def test_trailing_newline_run_id_is_rejected() -> None:
    with pytest.raises(KeyLayoutError):
        check_run_id("abc\n")


def test_run_id_property() -> None:
    rng = random.Random("run-ids")
    ok = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-"
    bad = "/*$?#@ .:,;é\t\n\x00"
    for _ in range(300):
        run = "".join(rng.choice(ok) for _ in range(rng.randint(1, 64)))
        assert check_run_id(run) == run
        pos = rng.randint(0, len(run))
        broken = run[:pos] + rng.choice(bad) + run[pos:]
        with pytest.raises(KeyLayoutError):
            check_run_id(broken)
        with pytest.raises(KeyLayoutError):
            check_run_id(run + "x" * (65 - len(run)))


# ------------------------------------------------------------ the compiled fast path


def _outcome(decoder: Callable[..., Any], cls: type, payload: bytes, robot: str | None) -> str:
    """What a decoder made of a payload, in a form that tells 3 from 3.0 and -0.0 from 0.0."""
    try:
        return "ok " + repr(decoder(cls, payload, run=RUN, robot=robot))
    except ProtocolError as exc:
        return f"refused: {exc}"


def _record(kind: str) -> Any:
    """A valid record of type ``kind``: a message of SAMPLES, or a liveliness record."""
    from platoon.protocol.wire import LivelinessRecord

    if kind == LivelinessRecord.TYPE:
        return LivelinessRecord(run=RUN, key=f"platoon/{RUN}/alive/agent/{ROBOT}", alive=True)
    return SAMPLES[kind]()


#: Every record type, the recorder's liveliness records included.
RECORDS = (*TYPES, "liveliness")


def _variants(kind: str, rng: random.Random) -> Iterator[bytes]:
    """Payloads near a valid one: valid ones with other values, and broken ones."""
    import fuzz

    from platoon.protocol.wire import DEFAULT_STR_CHARS, RECORD_TYPES, message_fields

    base = msgpack.unpackb(encode(_record(kind)), raw=False)
    yield pack(base)
    # Every string field at its limit and one past it, in characters (not bytes).
    for f in message_fields(RECORD_TYPES[kind]):
        if f.wire.kind == "str" and f.name in base:
            limit = DEFAULT_STR_CHARS if f.wire.limit is None else f.wire.limit
            for n in (limit, limit + 1):
                for ch in ("x", "é", "😀"):
                    yield pack({**base, f.name: ch * n})
    for _ in range(80):
        d = dict(base)
        for key, value in base.items():
            bad = rng.random() < 0.06  # most variants stay valid: a few fields go wrong
            if isinstance(value, float):
                good = [rng.uniform(-1e6, 1e6), -0.0, 0, 3, 2**53 + 1, 1e308, 5e-324]
                wrong = [math.nan, math.inf, -math.inf, True, None, "1", [1.0]]
                d[key] = rng.choice(wrong if bad else good)
            elif isinstance(value, list) and value and all(isinstance(x, float) for x in value):
                good = [[rng.uniform(-9, 9) for _ in value], [0, -0.0, 1][: len(value)]]
                wrong = [[1.0] * (len(value) + 1), None, [math.nan] * len(value), []]
                d[key] = rng.choice(wrong if bad else good)
            elif isinstance(value, int) and not isinstance(value, bool) and key != "schema":
                good = [value, 0, 1, I63 - 1] if key != "lead_k" and key != "age" else [value, -1]
                d[key] = rng.choice([-2, I63, 2**64 - 1, 1.0, False] if bad else good)
            elif isinstance(value, str) and key not in ("type", "run", "robot", "method"):
                good = [value, "", "é" * 64, "x" * 200]
                d[key] = rng.choice(["é" * 5000, 7, b"x"] if bad else good)
        if rng.random() < 0.1:
            d.pop(rng.choice(sorted(d)))
        if rng.random() < 0.05:
            d["extra"] = 1
        yield pack(d)
    muts = fuzz._mutations(base, rng)
    for _ in range(40):
        i = rng.randrange(len(muts) - 2)  # not the megabyte ones
        yield muts[i]()


@pytest.mark.parametrize("kind", RECORDS)
def test_the_compiled_decoder_agrees_with_the_checked_one_on_every_payload(kind: str) -> None:
    """The fast path accepts exactly what the field-by-field checks accept, and gives the
    same message (the same types and bits); what it refuses, the checks name."""
    from platoon.protocol.wire import RECORD_TYPES, decode, decode_checked

    cls = RECORD_TYPES[kind]
    rng = random.Random(f"compiled-{kind}")
    accepted = 0
    for payload in _variants(kind, rng):
        for robot in (ROBOT, None, "f2") if kind in WITH_ROBOT else (None,):
            fast = _outcome(decode, cls, payload, robot)
            checked = _outcome(decode_checked, cls, payload, robot)
            assert fast == checked, payload
            accepted += fast.startswith("ok")
    assert accepted > 10  # the variants include valid messages, not only broken ones


def test_the_hot_messages_have_a_compiled_decoder() -> None:
    from platoon.protocol.wire import _COMPILED

    for cls in (MeasMsg, CmdMsg, StateMsg, EventMsg):
        assert _COMPILED[cls].decoder is not None, cls.__name__


def test_free_form_maps_encode_only_what_the_reference_encoding_does() -> None:
    """msgspec encodes sets, datetimes and the like; a message with a free-form map is
    encoded by msgpack-python, which refuses them, as before."""
    import datetime

    gains = _gains()
    for value in ({1, 2}, datetime.datetime(2026, 1, 1)):
        bad = msgspec.structs.replace(gains, certificate={**gains.certificate, "x": value})
        with pytest.raises(TypeError):
            encode(bad)


@pytest.mark.parametrize("kind", RECORDS)
def test_msgspec_encodes_the_same_bytes_as_the_reference_encoding(kind: str) -> None:
    from platoon.protocol.wire import _PLANS, RECORD_TYPES, _encode_dict, decode_checked

    cls = RECORD_TYPES[kind]
    plan = _PLANS[cls]
    rng = random.Random(f"encode-{kind}")
    seen = 0
    for payload in _variants(kind, rng):
        try:
            msg = decode_checked(cls, payload, run=RUN, robot=None)
        except ProtocolError:
            continue
        body = getattr(msg, plan.body_attr) if plan.body_attr else msg
        assert encode(msg) == _encode_dict(msg, plan, body)
        seen += 1
    assert seen > 5
