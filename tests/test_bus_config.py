"""The bus configuration (tools/bus/config.py): what every session of ours is, over real
Zenoh sessions of this process."""

from __future__ import annotations

import errno
import os
import queue
import socket
import sys
from pathlib import Path

import pytest
import zenoh

from platoon.tools.bus.config import client_config, hub_config, reserved_loopback_endpoint

SHM_DIR = Path("/dev/shm")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="held only on Linux")
def test_a_reserved_port_is_refused_to_others_until_released() -> None:
    with reserved_loopback_endpoint() as endpoint:
        port = int(endpoint.rsplit(":", 1)[1])
        with socket.socket() as other, pytest.raises(OSError) as err:
            other.bind(("127.0.0.1", port))
        assert err.value.errno == errno.EADDRINUSE, err.value
    with socket.socket() as other:
        other.bind(("127.0.0.1", port))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="held only on Linux")
def test_the_world_listens_on_a_port_while_it_is_reserved() -> None:
    # Zenoh's listener sets SO_REUSEADDR, as the reservation does, and only one listens.
    with reserved_loopback_endpoint() as endpoint, zenoh.open(hub_config([endpoint])) as hub:
        with zenoh.open(client_config([endpoint], timeout_s=5.0)) as client:
            assert list(client.info.peers_zid()) == [hub.info.zid()]


@pytest.mark.skipif(not SHM_DIR.is_dir(), reason="no /dev/shm on this system")
def test_our_sessions_never_use_shared_memory() -> None:
    # Zenoh sends a payload above its threshold (3 KiB) through a /dev/shm segment when
    # both ends allow it; a receiver that cannot take the buffer drops the message
    # silently. A 32-robot chain's scenario reply is 10 KiB.
    with reserved_loopback_endpoint() as endpoint, zenoh.open(hub_config([endpoint])) as hub:
        with zenoh.open(client_config([endpoint])) as client:
            _big_reply(hub, client)


def _big_reply(hub: zenoh.Session, client: zenoh.Session) -> None:
    payload = os.urandom(16 * 1024)
    queries: queue.SimpleQueue[zenoh.Query] = queue.SimpleQueue()  # callbacks only enqueue
    queryable = hub.declare_queryable("platoon/big/scenario", queries.put)
    before = {p.name for p in SHM_DIR.iterdir()}
    try:
        pending = client.get("platoon/big/scenario", timeout=10.0)  # returns at once
        with queries.get(timeout=10.0) as query:
            query.reply(query.key_expr, payload)
        replies = [r.ok for r in pending]
    finally:
        queryable.undeclare()
    assert [r.payload.to_bytes() for r in replies if r is not None] == [payload]
    created = {p.name for p in SHM_DIR.iterdir()} - before
    assert not {name for name in created if name.endswith(".zenoh")}, created
