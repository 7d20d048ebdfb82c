"""Finding a run on the bus: ask the world's scenario queryable.

Every client that needs the scenario (agents, the recorder) uses :func:`fetch_scenario`.
It lives here, not with the agent, so that a client that controls nothing does not load
the LMI stack (cvxpy) to find its run.
"""

from __future__ import annotations

import time

import zenoh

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
    """
    selector = SCENARIO_ANY_RUN if run is None else RunKeys(run).scenario
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        replies = list(session.get(selector, timeout=max(0.1, min(2.0, left))))
        found: dict[str, Scenario] = {}
        for reply in replies:
            sample = reply.ok
            if sample is None:
                continue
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
        if time.monotonic() >= deadline:
            what = "any run" if run is None else f"run {run!r}"
            raise NoWorld(f"no world answered for {what} within {timeout_s:g} s")
