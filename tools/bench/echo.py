"""The echo platoons of ``platoon bench``: the bus's own lockstep limit, two ways.

An echo agent answers each measurement at once with a command of the same tick, and the
echo world publishes one measurement per robot per tick and waits for every reply: no
physics, no control, no channel model, no recording. Both use the project's session
setup (:mod:`platoon.tools.bus.config`) and QoS (:mod:`platoon.protocol.bus`), and then:

- **lean** (the floor every ratio is taken against): raw msgpack payloads with the same
  fields as the real messages, no validation, and each subscription read with ``recv()``
  from a Zenoh FIFO channel in the main thread, world and agents alike: the least a
  platoon on this bus can do per tick;
- **ours**: the project's inbox hand-off (a Zenoh callback that enqueues, the main loop
  that waits) and its validating encodings (:mod:`platoon.protocol.wire`), so the only
  difference from a real lockstep run is the work the real world and agents do per tick.

Run an agent as ``python -m platoon.tools.bench.echo --robot R --connect EP --run RUN
[--lean]``; it exits
when the world sends an empty payload on its measurement key (the bench's own stop, not
part of the platoon protocol), or when the world's session goes away.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import zenoh

from platoon.protocol.bus import CMD_QOS, MEAS_QOS, Inbox
from platoon.protocol.keys import RunKeys
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.wire import CmdMsg, MeasMsg, decode_cmd, decode_meas, encode
from platoon.tools.bus.config import client_config, hub_config, reserved_loopback_endpoint
from platoon.tools.launch.children import (
    DIE_WITH_PARENT_ENV,
    die_with_parent,
    python_module_argv,
)

__all__ = ["EchoResult", "echo_floor"]

#: Wall seconds an echo world waits for its agents, and for any one tick's replies.
ECHO_TIMEOUT_S = 60.0


class EchoError(RuntimeError):
    """The echo platoon did not come up or stopped answering."""


@dataclass(frozen=True)
class EchoResult:
    """One echo run: ``ticks`` lockstep ticks of ``n`` robots."""

    n: int
    ticks: int
    wall_s: float
    tick_ns: np.ndarray  # per tick: first measurement published → last reply received
    lean: bool = False

    @property
    def ticks_per_s(self) -> float:
        return self.ticks / self.wall_s


def _agent(robot: str, connect: str, run: str) -> None:
    die_with_parent()  # a killed bench leaves no echo agent behind
    keys = RunKeys(run)
    inbox = Inbox()
    with zenoh.open(client_config([connect])) as session:
        pub = session.declare_publisher(keys.cmd(robot), **CMD_QOS)
        session.declare_subscriber(keys.meas(robot), inbox.sink("meas"))
        session.liveliness().declare_token(keys.alive_agent(robot))
        seq = 0
        while True:
            got = inbox.get(ECHO_TIMEOUT_S)
            if got is None:
                return  # the world is gone
            payload = got[1].payload.to_bytes()
            if not payload:
                return
            m = decode_meas(payload, run=run, robot=robot).meas
            cmd = Command(k=m.k, robot=robot, a=0.0, omega=0.0, u=(0.0, 0.0), u_fb=(0.0, 0.0))
            pub.put(encode(CmdMsg(run=run, seq=seq, cmd=cmd)))
            seq += 1


def _lean_agent(robot: str, connect: str, run: str) -> None:
    die_with_parent()  # a killed bench leaves no echo agent behind
    keys = RunKeys(run)
    with zenoh.open(client_config([connect])) as session:
        pub = session.declare_publisher(keys.cmd(robot), **CMD_QOS)
        sub = session.declare_subscriber(keys.meas(robot), zenoh.handlers.FifoChannel(256))
        session.liveliness().declare_token(keys.alive_agent(robot))
        seq = 0
        while True:
            payload = sub.recv().payload.to_bytes()
            if not payload:
                return
            m = msgpack.unpackb(payload)["meas"]
            cmd = {"k": m["k"], "robot": robot, "a": 0.0, "omega": 0.0, "u": [0.0, 0.0]}
            cmd["u_fb"] = [0.0, 0.0]
            pub.put(msgpack.packb({"schema": 1, "type": "cmd", "run": run, "seq": seq, "cmd": cmd}))
            seq += 1


def _lean_meas(run: str, k: int, i: int, robot: str) -> bytes:
    """A measurement as the wire carries it (the same fields), packed without validation."""
    m = {"k": k, "robot": robot, "pos": [0.1 * i, 0.2], "vel": [0.3, 0.4], "theta": 0.5}
    m["v"] = 0.6
    return msgpack.packb({"schema": 1, "type": "meas", "run": run, "seq": k, "meas": m})


class _Watchdog:
    """Unblocks the lean world's ``recv()`` if no reply comes: after ``timeout_s`` of no
    progress it puts an empty payload on a key of its own that the world's command
    subscription matches (a Zenoh call from this thread, never from a callback)."""

    def __init__(self, session: zenoh.Session, key: str, timeout_s: float) -> None:
        import threading

        self.pub = session.declare_publisher(key)
        self.timeout_s = timeout_s
        self.beat = time.monotonic()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.done.wait(1.0):
            if time.monotonic() - self.beat > self.timeout_s:
                self.pub.put(b"")
                self.beat = time.monotonic()

    def close(self) -> None:
        self.done.set()
        self.thread.join()
        self.pub.undeclare()


def _lean_ticks(
    run: str, pubs: dict[str, Any], fifo: Any, tick_ns: np.ndarray, watchdog: _Watchdog
) -> None:
    n = len(pubs)
    for k in range(len(tick_ns)):
        start = time.perf_counter_ns()
        for i, (r, pub) in enumerate(pubs.items()):
            pub.put(_lean_meas(run, k, i, r))
        waiting = n
        while waiting:
            payload = fifo.recv().payload.to_bytes()
            if not payload:
                raise EchoError(f"no echo from {waiting} agent(s) at tick {k}")
            if msgpack.unpackb(payload)["cmd"]["k"] == k:
                waiting -= 1
        watchdog.beat = time.monotonic()
        tick_ns[k] = time.perf_counter_ns() - start


def _our_ticks(keys: RunKeys, pubs: dict[str, Any], inbox: Inbox, tick_ns: np.ndarray) -> None:
    run = keys.run
    for k in range(len(tick_ns)):
        start = time.perf_counter_ns()
        for i, (r, pub) in enumerate(pubs.items()):
            m = Measurement(k=k, robot=r, pos=(0.1 * i, 0.2), vel=(0.3, 0.4), theta=0.5, v=0.6)
            pub.put(encode(MeasMsg(run=run, seq=k, meas=m)))
        waiting = set(pubs)
        while waiting:
            got = inbox.get(ECHO_TIMEOUT_S)
            if got is None:
                raise EchoError(f"no echo from {sorted(waiting)} at tick {k}")
            if got[0] != "cmd":
                continue
            robot = keys.last_segment(str(got[1].key_expr))
            msg = decode_cmd(got[1].payload.to_bytes(), run=run, robot=robot)
            if msg.k == k:
                waiting.discard(robot)
        tick_ns[k] = time.perf_counter_ns() - start


def echo_floor(n: int, ticks: int, *, lean: bool = False) -> EchoResult:
    """Run an echo platoon of ``n`` agent processes for ``ticks`` lockstep ticks
    (``lean``: the floor, raw msgpack and FIFO channels read with ``recv()``)."""
    run = f"echo{n}"
    keys = RunKeys(run)
    robots = [f"r{i}" for i in range(n)]
    inbox = Inbox()
    procs: list[subprocess.Popen[bytes]] = []
    with reserved_loopback_endpoint() as endpoint, zenoh.open(hub_config([endpoint])) as session:
        pubs = {r: session.declare_publisher(keys.meas(r), **MEAS_QOS) for r in robots}
        fifo = None
        if lean:
            fifo = session.declare_subscriber(keys.cmd_all, zenoh.handlers.FifoChannel(4096))
        else:
            session.declare_subscriber(keys.cmd_all, inbox.sink("cmd"))
        session.liveliness().declare_subscriber(keys.alive_agents, inbox.sink("alive"))
        watchdog = None
        try:
            for r in robots:
                argv = python_module_argv("platoon.tools.bench.echo", "--robot", r)
                argv += ["--connect", endpoint, "--run", run, *(["--lean"] if lean else [])]
                env = {**os.environ, DIE_WITH_PARENT_ENV: str(os.getpid())}
                procs.append(subprocess.Popen(argv, stdin=subprocess.DEVNULL, env=env))
            alive: set[str] = set()
            while len(alive) < n:
                got = inbox.get(ECHO_TIMEOUT_S)
                if got is None:
                    raise EchoError(f"only {len(alive)} of {n} echo agents came up")
                if got[0] == "alive" and got[1].kind == zenoh.SampleKind.PUT:
                    alive.add(keys.last_segment(str(got[1].key_expr)))
            tick_ns = np.empty(ticks, dtype=np.int64)
            t0 = time.perf_counter()
            if fifo is not None:
                watchdog = _Watchdog(session, keys.cmd("watchdog"), ECHO_TIMEOUT_S)
                _lean_ticks(run, pubs, fifo, tick_ns, watchdog)
            else:
                _our_ticks(keys, pubs, inbox, tick_ns)
            wall = time.perf_counter() - t0
            for pub in pubs.values():
                pub.put(b"")
            for p in procs:
                p.wait(timeout=ECHO_TIMEOUT_S)
        finally:
            if watchdog is not None:
                watchdog.close()
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    return EchoResult(n=n, ticks=ticks, wall_s=wall, tick_ns=tick_ns, lean=lean)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m platoon.tools.bench.echo")
    parser.add_argument("--robot", required=True)
    parser.add_argument("--connect", required=True)
    parser.add_argument("--run", required=True)
    parser.add_argument("--lean", action="store_true")
    args = parser.parse_args(argv)
    (_lean_agent if args.lean else _agent)(args.robot, args.connect, args.run)


if __name__ == "__main__":
    main()
