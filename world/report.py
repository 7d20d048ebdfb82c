"""The world's counters and its report, ``world.json`` (docs/outputs.md)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from platoon.protocol.wire import GainsMsg


class _Options(Protocol):
    """The options of the world the report states (:class:`~platoon.world.process.WorldOptions`)."""

    run: str
    clock: str
    policy: str
    hold_s: float
    deadline_s: float


__all__ = ["WorldStats", "world_report"]


@dataclass
class WorldStats:
    """What the world counts while it runs: messages per key, rejections, late and missing
    commands, the loss policy's ticks, and the clocks' timing."""

    published: Counter[str] = field(default_factory=Counter)
    received: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    rejection_reasons: Counter[str] = field(default_factory=Counter)
    stale: Counter[str] = field(default_factory=Counter)
    deadline_misses: Counter[str] = field(default_factory=Counter)
    held_ticks: Counter[str] = field(default_factory=Counter)
    braked_ticks: Counter[str] = field(default_factory=Counter)
    #: Realtime: per tick, wall seconds between a tick's due time and the world waking.
    jitter: list[float] = field(default_factory=list)
    #: Lockstep: per tick, wall ns from publishing the measurements to the last reply.
    round_trip_ns: list[int] = field(default_factory=list)


def world_report(
    opts: _Options,
    stats: WorldStats,
    *,
    wall: float,
    startup_wait: float,
    gains: dict[str, GainsMsg],
    saturations: dict[str, dict[str, int]],
    faults: dict[str, Any],
    events: list[dict[str, Any]],
    failed: str | None,
) -> dict[str, Any]:
    """The world report: the run's options, bus counters, timing, agents' gains and events."""
    jitter = np.abs(np.array(stats.jitter)) if stats.jitter else np.zeros(1)
    trip = np.array(stats.round_trip_ns or [0], dtype=np.float64) / 1e3
    return {
        "run": opts.run,
        "clock": opts.clock,
        "policy": opts.policy,
        "hold_s": opts.hold_s,
        "deadline_s": opts.deadline_s,
        "wall_time": wall,
        "startup_wait_s": startup_wait,
        "bus": {
            "published": dict(sorted(stats.published.items())),
            "received": dict(sorted(stats.received.items())),
            "rejected": dict(sorted(stats.rejected.items())),
            "rejection_reasons": dict(stats.rejection_reasons),
            "stale_commands": dict(stats.stale),
            "deadline_misses": dict(stats.deadline_misses),
            "held_ticks": dict(stats.held_ticks),
            "braked_ticks": dict(stats.braked_ticks),
        },
        "realtime": None
        if opts.clock != "realtime"
        else {
            "ticks": len(stats.jitter),
            "jitter_p50_s": float(np.percentile(jitter, 50)),
            "jitter_p99_s": float(np.percentile(jitter, 99)),
            "jitter_max_s": float(jitter.max()),
        },
        "lockstep": None
        if opts.clock != "lockstep"
        else {
            "ticks": len(stats.round_trip_ns),
            "round_trip_p50_us": float(np.percentile(trip, 50)),
            "round_trip_p99_us": float(np.percentile(trip, 99)),
            "round_trip_max_us": float(trip.max()),
        },
        "agents": {
            r: {
                "method": g.method,
                "K": [list(row) for row in g.K],
                "P": [list(row) for row in g.P],
                "certificate": g.certificate,
                "startup_s": g.startup_s,
                "law": g.law,
            }
            for r, g in sorted(gains.items())
        },
        "saturations": saturations,
        "faults": faults,
        "events": events,
        "failed": failed,
    }
