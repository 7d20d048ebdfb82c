"""The one place that turns command-line options into a :class:`zenoh.Config`.

Every platoon process uses explicit endpoints with multicast scouting off, so sessions
find each other only where they are told to (and tests stay on loopback). The world is
the hub: it listens (peer mode by default, router mode on request), and every other
process is a client that connects to it. Clients in peer mode would need a full mesh;
through the hub, a single reachable endpoint is enough, on one machine or several.
"""

from __future__ import annotations

import contextlib
import json
import socket
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import zenoh

from platoon.protocol.errors import PlatoonError
from platoon.tools.bus import security
from platoon.tools.bus.endpoints import DEFAULT_CONNECT_TIMEOUT_S

__all__ = [
    "ConfigError",
    "client_config",
    "hub_config",
    "reserved_loopback_endpoint",
]


#: Batches Zenoh may queue per priority and link before a put waits (its default is 2;
#: 16 is the most it accepts).
TX_QUEUE_BATCHES = 16
_PRIORITIES = (
    "real_time",
    "interactive_high",
    "interactive_low",
    "data_high",
    "data",
    "data_low",
    "background",
)

#: Milliseconds between a client's attempts to reach an endpoint that does not answer yet.
CONNECT_RETRY_MS = 50


class ConfigError(PlatoonError, ValueError):
    """A bad endpoint or Zenoh option."""


def _base(mode: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # No shared memory. Zenoh sends a payload above 3 KiB between processes of one host
    # through /dev/shm, and in 1.10 a process that starts SHM deletes every *.zenoh file
    # no one holds locked, a segment just created by another process included: its
    # receivers then fail to open it and drop each message with only a debug log. That
    # lost every scenario reply to two agents that started while the world made its pool
    # (docs/protocol.md, "Topology"). Of our messages only the scenario reply gets that
    # large (3.2 KiB for printed case 2, 10 KiB for a 32-robot chain), and it is sent
    # once per client: SHM buys nothing here.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    # Every express message is a batch of its own, and Zenoh queues two batches per
    # priority and link by default: the world's third measurement of a tick to the
    # recorder's link then waited in put() for the link's TX thread (BLOCK congestion
    # control). A deeper queue removes that wait (docs/performance.md); batches are
    # allocated lazily, so an idle priority costs nothing.
    sizes = {p: TX_QUEUE_BATCHES for p in _PRIORITIES}
    conf.insert_json5("transport/link/tx/queue/size", json.dumps({"control": 2, **sizes}))
    return conf


def _check_endpoints(endpoints: Sequence[str], option: str) -> list[str]:
    out = []
    for ep in endpoints:
        proto, sep, addr = ep.partition("/")
        if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream") or not addr:
            raise ConfigError(f"{option} {ep!r} is not an endpoint like tcp/127.0.0.1:7447")
        out.append(ep)
    return out


def _check_secure(endpoints: Sequence[str], option: str) -> None:
    plain = [ep for ep in endpoints if not ep.startswith("tls/")]
    if plain:
        raise ConfigError(
            f"--secure needs TLS endpoints: {option} {plain[0]!r} is not tls/HOST:PORT"
        )


def hub_config(
    listen: Sequence[str],
    *,
    mode: str = "peer",
    secure: Path | None = None,
    run: str | None = None,
    robots: Sequence[str] = (),
) -> zenoh.Config:
    """Configuration of the world: listen on ``listen``, connect nowhere.

    With ``secure`` (a ``platoon certs`` directory), the world is a router that serves
    mutual TLS, checks user/password and enforces the access rules of run ``run`` for
    ``robots`` (:mod:`platoon.tools.bus.security`); ``mode`` must then be ``router``.
    """
    if mode not in ("peer", "router"):
        raise ConfigError(f"--mode must be peer or router, got {mode!r}")
    endpoints = _check_endpoints(listen, "--listen")
    if secure is not None and mode != "router":
        raise ConfigError("--secure needs --mode router: the router enforces the access rules")
    conf = _base(mode)
    conf.insert_json5("listen/endpoints", json.dumps(endpoints))
    # Fail loudly when the port is taken instead of retrying forever.
    conf.insert_json5("listen/exit_on_failure", "true")
    if secure is not None:
        if run is None:
            raise ConfigError("--secure needs the run id: the access rules name its keys")
        _check_secure(endpoints, "--listen")
        security.apply_hub(conf, secure, run, robots)
    return conf


def client_config(
    connect: Sequence[str],
    *,
    timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    secure: Path | None = None,
    identity: str | None = None,
) -> zenoh.Config:
    """Configuration of an agent, recorder or tool: a client of the world at ``connect``.

    With ``secure``, the session connects over mutual TLS as ``identity`` (a robot id,
    ``recorder`` or ``operator``) with that identity's certificate and password.
    """
    endpoints = _check_endpoints(connect, "--connect")
    conf = _base("client")
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("connect/timeout_ms", json.dumps(int(timeout_s * 1000)))
    conf.insert_json5("connect/exit_on_failure", "true")
    # Zenoh's first retry would come after a second: a client started together with the
    # world (platoon run) connects within CONNECT_RETRY_MS of the world listening.
    retry = {"period_init_ms": CONNECT_RETRY_MS, "period_max_ms": CONNECT_RETRY_MS}
    conf.insert_json5("connect/retry", json.dumps({**retry, "period_increase_factor": 1.0}))
    if secure is not None:
        if identity is None:
            raise ConfigError("--secure needs an identity")
        _check_secure(endpoints, "--connect")
        security.apply_client(conf, secure, identity)
    return conf


@contextlib.contextmanager
def reserved_loopback_endpoint(scheme: str = "tcp") -> Iterator[str]:
    """A ``tcp`` (or, with ``scheme="tls"``, TLS) endpoint on 127.0.0.1, its port held free
    for the ``with`` block.

    The kernel chooses the port. On Linux a socket bound to it with ``SO_REUSEADDR``, and
    never listening, holds it until the block ends: a process that asks the kernel for a
    free port meanwhile (another run's launcher, a test on the other worker) is never
    given it, while a listener that sets ``SO_REUSEADDR`` too, as Zenoh's does, can bind
    it. So hold it at least until the world listens. Elsewhere the BSD rules would refuse
    the world's bind, so the port is only chosen, and another process could take it
    before the world binds it: the world then fails to start with "port in use", and the
    launcher says so.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        if sys.platform.startswith("linux"):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("127.0.0.1", 0))
            yield f"{scheme}/127.0.0.1:{s.getsockname()[1]}"
            return
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    yield f"{scheme}/127.0.0.1:{port}"
