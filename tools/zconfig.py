"""The one place that turns command-line options into a :class:`zenoh.Config`.

Every platoon process uses explicit endpoints with multicast scouting off, so sessions
find each other only where they are told to (and tests stay on loopback). The world is
the hub: it listens (peer mode by default, router mode on request), and every other
process is a client that connects to it. Clients in peer mode would need a full mesh;
through the hub, a single reachable endpoint is enough, on one machine or several.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence

import zenoh

from protocol.errors import PlatoonError
from tools.options import DEFAULT_ENDPOINT

__all__ = [
    "DEFAULT_ENDPOINT",
    "ConfigError",
    "client_config",
    "free_loopback_endpoint",
    "hub_config",
]


class ConfigError(PlatoonError, ValueError):
    """A bad endpoint or Zenoh option."""


def _base(mode: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def _check_endpoints(endpoints: Sequence[str], option: str) -> list[str]:
    out = []
    for ep in endpoints:
        proto, sep, addr = ep.partition("/")
        if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream") or not addr:
            raise ConfigError(f"{option} {ep!r} is not an endpoint like tcp/127.0.0.1:7447")
        out.append(ep)
    return out


def hub_config(listen: Sequence[str], *, mode: str = "peer") -> zenoh.Config:
    """Configuration of the world: listen on ``listen``, connect nowhere."""
    if mode not in ("peer", "router"):
        raise ConfigError(f"--mode must be peer or router, got {mode!r}")
    conf = _base(mode)
    conf.insert_json5("listen/endpoints", json.dumps(_check_endpoints(listen, "--listen")))
    # Fail loudly when the port is taken instead of retrying forever.
    conf.insert_json5("listen/exit_on_failure", "true")
    return conf


def client_config(connect: Sequence[str], *, timeout_s: float = 10.0) -> zenoh.Config:
    """Configuration of an agent, recorder or tool: a client of the world at ``connect``."""
    conf = _base("client")
    conf.insert_json5("connect/endpoints", json.dumps(_check_endpoints(connect, "--connect")))
    conf.insert_json5("connect/timeout_ms", json.dumps(int(timeout_s * 1000)))
    conf.insert_json5("connect/exit_on_failure", "true")
    return conf


def free_loopback_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 whose port was free a moment ago.

    The port is chosen by the kernel; another process could take it before the world
    binds it, in which case the world fails to start with "port in use" and the launcher
    says so.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"
