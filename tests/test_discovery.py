"""Finding the world's scenario (protocol/discovery.py), over real Zenoh sessions.

The hub and the client are sessions of this process, configured as the world and an
agent are (tools/bus/config.py); the distributed tests cover the same path between
processes.
"""

from __future__ import annotations

import math
import os
import queue
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from platoon.protocol.constants import FETCH_RETRY_S
from platoon.protocol.discovery import NoWorld, fetch_scenario
from platoon.tools.bus.config import client_config, free_loopback_endpoint, hub_config

SHM_DIR = Path("/dev/shm")


@pytest.fixture
def hub_and_client() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    endpoint = free_loopback_endpoint()
    with zenoh.open(hub_config([endpoint])) as hub, zenoh.open(client_config([endpoint])) as c:
        yield hub, c


def _tally(message: str) -> tuple[int, int, int]:
    got = re.search(r"\((\d+) quer(?:y|ies): (\d+) came back empty, (\d+) timed out", message)
    assert got is not None, message
    n, empty, timed_out = (int(g) for g in got.groups())
    return n, empty, timed_out


def test_a_fetch_for_a_run_nobody_serves_paces_its_queries_and_says_they_came_back_empty(
    hub_and_client: tuple[zenoh.Session, zenoh.Session],
) -> None:
    hub, client = hub_and_client
    timeout_s = 1.0
    with pytest.raises(NoWorld) as err:
        fetch_scenario(client, "nobody", timeout_s)
    message = str(err.value)
    n, empty, timed_out = _tally(message)
    assert (empty, timed_out) == (n, 0)
    # One query per FETCH_RETRY_S at most (and the last at the deadline), not a spin: a
    # query for a key nobody serves comes back in well under a millisecond.
    assert 2 <= n <= math.floor(timeout_s / FETCH_RETRY_S) + 1, message
    assert message.endswith(f"connected to peer {hub.info.zid()})"), message


def test_a_world_that_does_not_answer_is_told_from_no_world(
    hub_and_client: tuple[zenoh.Session, zenoh.Session],
) -> None:
    hub, client = hub_and_client
    held: list[zenoh.Query] = []  # never answered (dropped when the test ends)
    queryable = hub.declare_queryable("platoon/mute/scenario", held.append)
    try:
        with pytest.raises(NoWorld) as err:
            fetch_scenario(client, "mute", 0.5)
        n, empty, timed_out = _tally(str(err.value))
        assert n == timed_out >= 1 and empty == 0, str(err.value)
    finally:
        queryable.undeclare()
        held.clear()


@pytest.mark.skipif(not SHM_DIR.is_dir(), reason="no /dev/shm on this system")
def test_our_sessions_never_use_shared_memory(
    hub_and_client: tuple[zenoh.Session, zenoh.Session],
) -> None:
    # Zenoh sends a payload above its threshold (3 KiB) through a /dev/shm segment when
    # both ends allow it; a receiver that cannot take the buffer drops the message
    # silently. A 32-robot chain's scenario reply is 10 KiB.
    hub, client = hub_and_client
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
