"""Finding a run on the bus: ask the world's scenario queryable.

Every client that needs the scenario (agents, the recorder) uses :func:`fetch_scenario`.
It lives here, not with the agent, so that a client that controls nothing does not load
the LMI stack (cvxpy) to find its run.
"""

from __future__ import annotations

import time

import zenoh

from platoon.protocol.constants import FETCH_RETRY_S
from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import SCENARIO_ANY_RUN, RunKeys
from platoon.protocol.scenario import Scenario, parse_scenario
from platoon.protocol.wire import ProtocolError, decode_scenario

__all__ = ["DiscoveryError", "NoWorld", "fetch_scenario"]


class DiscoveryError(PlatoonError, RuntimeError):
    """The worlds that answered cannot be used: a bad reply, or several runs."""


class NoWorld(PlatoonError, TimeoutError):
    """No world answered in time (wrong endpoint or run id, or not up)."""


def fetch_scenario(
    session: zenoh.Session, run: str | None, timeout_s: float
) -> tuple[str, Scenario]:
    """Ask the world for its scenario; return ``(run, scenario)``.

    With ``run = None`` every world on the bus is asked, and exactly one must answer.
    Queries are retried until ``timeout_s`` passes, since the world may still be starting.
    A query that comes back before its own timeout without a scenario (at once and empty
    when the hub knows no world for the key) is repeated only :data:`FETCH_RETRY_S` after
    it was sent, not at once.

    Raises
    ------
    NoWorld
        No world answered in time. The message counts the queries that came back empty
        (the query was closed with no reply: no world serves the key, or a world's reply
        was lost on the way) and those that timed out (nothing closed the query), and
        names what the session is connected to.
    DiscoveryError
        A world sent a bad scenario, or several runs answered a query without ``run``.
    """
    selector = SCENARIO_ANY_RUN if run is None else RunKeys(run).scenario
    deadline = time.monotonic() + timeout_s
    empty = timed_out = errors = 0
    while True:
        sent = time.monotonic()
        wait = max(0.1, min(2.0, deadline - sent))
        replies = list(session.get(selector, timeout=wait))
        found: dict[str, Scenario] = {}
        for reply in replies:
            sample = reply.ok
            if sample is None:
                continue  # an error reply: Zenoh's own when the query times out
            key = str(sample.key_expr)
            key_run = key.split("/")[1]
            try:
                msg = decode_scenario(sample.payload.to_bytes(), run=key_run)
            except ProtocolError as exc:
                raise DiscoveryError(f"the world at {key} sent a bad scenario: {exc}") from None
            scn = parse_scenario(msg.text, f"{msg.source} (from the world of run {key_run})")
            if msg.seed is not None or msg.noise_free:
                scn = scn.with_overrides(seed=msg.seed, noise_free=msg.noise_free)
            found[key_run] = scn

        if len(found) == 1:
            ((run_id, scenario),) = found.items()
            return run_id, scenario
        if len(found) > 1:
            raise DiscoveryError(
                f"several runs answer ({', '.join(sorted(found))}); choose one with --run"
            )
        now = time.monotonic()
        if not replies:
            empty += 1
        elif now - sent >= wait:
            timed_out += 1
        else:
            errors += 1
        if now >= deadline:
            what = "any run" if run is None else f"run {run!r}"
            raise NoWorld(
                f"no world answered for {what} within {timeout_s:g} s "
                f"({_tally(empty, timed_out, errors)}; {_connected_to(session)})"
            )
        # Pace queries that came back at once: without a world they would spin.
        time.sleep(max(0.0, min(sent + FETCH_RETRY_S, deadline) - now))


def _tally(empty: int, timed_out: int, errors: int) -> str:
    n = empty + timed_out + errors
    out = f"{n} {'query' if n == 1 else 'queries'}: {empty} came back empty, {timed_out} timed out"
    return out + (f", {errors} had only error replies" if errors else "")


def _connected_to(session: zenoh.Session) -> str:
    """What the session is connected to, for a message: ``connected to peer <zid>``."""
    nodes = [f"router {zid}" for zid in session.info.routers_zid()]
    nodes += [f"peer {zid}" for zid in session.info.peers_zid()]
    return "connected to " + (", ".join(nodes) if nodes else "nothing")
