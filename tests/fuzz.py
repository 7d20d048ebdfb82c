"""Malformed messages for the bus keys, generated from a seed (``tests/test_fuzz_world.py``).

Each generator returns ``(payload, outcome)`` pairs, where ``outcome`` is what the
receiver must do with it: ``"rejected"`` (a counted, recorded rejection) or ``"stale"``
(a well-formed reply to a tick already past, counted as stale).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import Any

import msgpack

from platoon.protocol.messages import Command, Measurement
from platoon.protocol.wire import (
    MAX_PAYLOAD_BYTES,
    CmdMsg,
    EventMsg,
    FaultCtlMsg,
    GainsMsg,
    MeasMsg,
    ProtocolError,
    encode,
)

Case = tuple[bytes, str]


def _pack(d: Any) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def valid_cmd(run: str, robot: str, k: int) -> dict[str, Any]:
    c = Command(k=k, robot=robot, a=0.1, omega=0.2, u=(0.3, 0.4), u_fb=(0.5, 0.6))
    return msgpack.unpackb(encode(CmdMsg(run=run, seq=0, cmd=c)))


def valid_meas(run: str, robot: str) -> dict[str, Any]:
    m = Measurement(k=3, robot=robot, pos=(0.1, 0.2), vel=(0.3, 0.4), theta=0.5, v=0.6)
    return msgpack.unpackb(encode(MeasMsg(run=run, seq=0, meas=m)))


def valid_event(run: str) -> dict[str, Any]:
    return msgpack.unpackb(
        encode(EventMsg(run=run, seq=0, k=3, kind="policy", robot=None, detail="x"))
    )


def valid_fault_ctl(run: str, robot: str) -> dict[str, Any]:
    """A live-fault request that the world would apply: drop half of ``robot``'s commands."""
    spec = {"link": "cmd", "robot": robot, "kind": "drop", "p": 0.5, "start": 0.0}
    msg = FaultCtlMsg(run=run, seq=0, k=0, op="add", spec=spec, robot=None, link=None)
    return msgpack.unpackb(encode(msg))


def valid_gains(run: str, robot: str) -> dict[str, Any]:
    eye = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))
    g = GainsMsg(
        run=run,
        seq=0,
        k=0,
        robot=robot,
        method="gain",
        K=((-1.0, 0.0, -1.0, 0.0), (0.0, -1.0, 0.0, -1.0)),
        P=eye,
        certificate={"certified": True},
        startup_s=0.1,
    )
    return msgpack.unpackb(encode(g))


def _deep(n: int) -> Any:
    x: Any = 0
    for _ in range(n):
        x = [x]
    return x


def _mutations(base: dict[str, Any], rng: random.Random) -> list[Callable[[], bytes]]:
    """Ways to break a well-formed message ``base``, each a thunk giving a payload."""
    keys = sorted(base)

    def replaced(key: str, value: Any) -> bytes:
        return _pack({**base, key: value})

    def without() -> bytes:
        d = dict(base)
        del d[rng.choice(keys)]
        return _pack(d)

    # The fields to break by value: the floats, or any body field of a message without.
    floats = [k for k in keys if isinstance(base[k], float)] or sorted(
        set(keys) - {"schema", "type", "run", "seq", "k"}
    )
    return [
        lambda: rng.randbytes(rng.randrange(0, 300)),  # random bytes
        lambda: _pack(base)[: rng.randrange(1, len(_pack(base)))],  # truncated msgpack
        lambda: _pack([base]),  # not a map
        lambda: _pack({1: 2, **{k: base[k] for k in keys[:2]}}),  # a key that is no string
        without,  # a missing field
        lambda: _pack({**base, "extra": 1}),  # an extra field
        lambda: replaced(rng.choice(floats), "1.0"),  # a string where a number belongs
        lambda: replaced(rng.choice(floats), rng.choice([math.nan, math.inf, -math.inf])),
        lambda: replaced("seq", -1),  # a sequence number below 0
        lambda: replaced("seq", 2**64 - 1),  # beyond 2^63
        lambda: replaced("k", 10**15),  # a tick far in the future
        lambda: replaced("run", "someone-else"),  # a wrong run id
        lambda: replaced("schema", 99),  # a wrong schema
        lambda: replaced("type", "event"),  # the wrong message type
        lambda: replaced("robot", "intruder"),  # a robot id other than the key's
        lambda: _pack({**base, "pad": _deep(300)}),  # deep nesting
        # The big ones last (see ``malformed``): a huge array, and an oversized payload.
        lambda: replaced(rng.choice(floats), [0.0] * 100_000),
        lambda: _pack({**base, "pad": "x" * (MAX_PAYLOAD_BYTES + 1)}),
    ]


def rejected_by(decode: Callable[..., Any], **context: Any) -> Callable[[bytes], bool]:
    """A ``keep`` for :func:`malformed`: payloads that ``decode(payload, **context)`` refuses."""

    def rejected(payload: bytes) -> bool:
        try:
            decode(payload, **context)
        except ProtocolError:
            return True
        return False

    return rejected


def malformed(
    base: dict[str, Any], n: int, seed: int, keep: Callable[[bytes], bool], big: int = 3
) -> list[Case]:
    """``n`` payloads built from ``base`` that ``keep`` says the receiver must reject.

    At most ``big`` of each of the two large kinds (a 100 000-element array, a payload
    over ``MAX_PAYLOAD_BYTES``), so a run is not spent moving megabytes.
    """
    rng = random.Random(seed)
    muts = _mutations(base, rng)
    out: list[Case] = []
    sizes = [0, 0]
    while len(out) < n:
        i = rng.randrange(len(muts))
        if i >= len(muts) - 2:
            if sizes[i - len(muts) + 2] >= big:
                continue
            sizes[i - len(muts) + 2] += 1
        payload = muts[i]()
        if keep(payload):
            out.append((payload, "rejected"))
    return out


def stale_cmds(run: str, robot: str, n: int) -> list[Case]:
    """``n`` well-formed replies to tick 0, which has passed when they are sent."""
    return [(_pack(valid_cmd(run, robot, 0)), "stale") for _ in range(n)]


def wrong_type_on(run: str, robot: str) -> bytes:
    """A valid measurement, on a key that carries something else."""
    m = Measurement(k=1, robot=robot, pos=(0.0, 0.0), vel=(0.0, 0.0), theta=0.0, v=0.0)
    return encode(MeasMsg(run=run, seq=0, meas=m))
