"""Finding the world's scenario (protocol/discovery.py), over real Zenoh sessions.

The hub and the client are sessions of this process, configured as the world and an
agent are (tools/bus/config.py); the distributed tests cover the same path between
processes.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator

import pytest
import zenoh
from helpers import reserve_endpoint

from platoon.protocol.constants import FETCH_RETRY_S
from platoon.protocol.discovery import NoWorld, fetch_scenario
from platoon.tools.bus.config import client_config, hub_config


@pytest.fixture
def hub_and_client() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    endpoint = reserve_endpoint()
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
