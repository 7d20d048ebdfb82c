"""``platoon check``: a run's verdict recomputed from its session log alone.

The log holds everything the checks need (docs/recording.md): the scenario (attached),
each agent's published gains and certificate, every state and command the world
applied, and its fault and bus events. A run made by hand (``platoon world``, agents
started one by one on other machines, an agent in another language) gets its verdict
from its recording exactly as ``platoon run`` computes it at the end of a run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from platoon.protocol.trajectory import Trajectory
from platoon.tools.log.session import RecordedRun, RunMessages
from platoon.tools.verdict.hypotheses import speed_clipped
from platoon.tools.verdict.records import Summary
from platoon.tools.verdict.summary import DesignInfo, build_summary

__all__ = ["summarise_log", "summarise_messages"]


def _design(rec: RunMessages, robot: str) -> DesignInfo:
    g = rec.gains.get(robot)
    if g is None:  # claims nothing: the verdict names it as not verified
        return DesignInfo.missing()
    return DesignInfo(g.method, np.array(g.K), np.array(g.P), dict(g.certificate), g.law)


def _saturations(rec: RunMessages, traj: Trajectory) -> dict[str, dict[str, int]]:
    """Saturation counts from the applied and requested commands and the speeds."""
    limit = rec.scenario.limits.speed
    out = {}
    for i, robot in enumerate(traj.robots):
        clipped = traj.cmd[:, i, :] != traj.requested[:, i, :]
        ok = ~np.isnan(traj.cmd[:, i, 0])
        accel = int(np.count_nonzero(clipped[:, 0] & ok))
        omega = int(np.count_nonzero(clipped[:, 1] & ok))
        speed = int(np.count_nonzero(speed_clipped(traj, i, limit)))
        out[robot] = {
            "accel": accel,
            "omega": omega,
            "speed": speed,
            "total": accel + omega + speed,
        }
    return out


def summarise_messages(
    msgs: RunMessages, *, mode: str, extra: dict[str, Any] | None = None
) -> Summary:
    """The summary (metrics, checks, verdict) of the run whose messages ``msgs`` holds.

    A partial run (a live viewer's messages so far) gives a summary whose checks cover
    the ticks received: the missing ones stay NaN and lower each check's coverage.
    """
    traj = msgs.trajectory()
    designs = {r.id: _design(msgs, r.id) for r in msgs.scenario.robots}
    recorded = int(np.count_nonzero(~np.isnan(traj.cmd[:, :, 0]).any(axis=1)))
    return build_summary(
        msgs.scenario,
        traj,
        designs,
        _saturations(msgs, traj),
        mode=mode,
        wall_time=0.0,
        extra={"run_id": msgs.run, "recorded_ticks": recorded, **(extra or {})},
        lockstep=msgs.clock != "realtime",
    )


def summarise_log(rec: RecordedRun) -> Summary:
    """The summary (metrics, checks, verdict) of the run recorded in ``rec``."""
    return summarise_messages(
        rec,
        mode="log",
        # A recovered copy of a salvaged file is complete, but the run in it is not.
        extra={"log": str(rec.log.path), "salvaged": rec.log.lost_data},
    )
