"""A recorded run, rebuilt from its MCAP log alone: scenario, trajectory, events, gaps.

Used by ``platoon info``, ``platoon plot``, regression replay and ``rerun``: everything
they need is in the file (:mod:`platoon.tools.log.reader`), so a log can be examined on a
machine that never saw the run.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from platoon.protocol.constants import CLOCKS
from platoon.protocol.keys import RunKeys, route
from platoon.protocol.scenario import Scenario, parse_scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, Trajectory
from platoon.protocol.wire import (
    RECORD_TYPES,
    CmdMsg,
    EventMsg,
    FaultMsg,
    GainsMsg,
    LivelinessRecord,
    MeasMsg,
    ProtocolError,
    StateMsg,
    decode,
)
from platoon.tools.log.reader import LogError, LogFile
from platoon.tools.verdict.truth import fill_true_errors

__all__ = ["ChannelInfo", "RecordedRun", "RunMessages", "load_run"]


@dataclass
class ChannelInfo:
    """Per-channel statistics computed from the messages in the file."""

    topic: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    gaps: int = 0
    epochs: int = 0
    undecodable: int = 0

    def rate_hz(self, span_s: float) -> float | None:
        """Messages per sim second over the log's span."""
        return self.count / span_s if span_s > 0 else None


@dataclass
class RunMessages:
    """The decoded messages of one run, as a log holds them or a live viewer receives them.

    :meth:`add` files each message; :meth:`trajectory` rebuilds the per-tick arrays.
    """

    run: str
    scenario: Scenario
    keys: RunKeys
    meas: dict[str, list[MeasMsg]] = field(default_factory=lambda: defaultdict(list))
    cmds: dict[str, list[CmdMsg]] = field(default_factory=lambda: defaultdict(list))
    states: dict[str, list[StateMsg]] = field(default_factory=lambda: defaultdict(list))
    gains: dict[str, GainsMsg] = field(default_factory=dict)
    events: list[EventMsg] = field(default_factory=list)
    faults: list[FaultMsg] = field(default_factory=list)

    def add(self, msg: Any, robot: str | None) -> None:
        """File one decoded message; ``robot`` is the robot its key names (or None)."""
        if isinstance(msg, MeasMsg):
            self.meas[msg.meas.robot].append(msg)
        elif isinstance(msg, CmdMsg):
            self.cmds[msg.cmd.robot].append(msg)
        elif isinstance(msg, StateMsg):
            self.states[msg.robot].append(msg)
        elif isinstance(msg, GainsMsg):
            self.gains.setdefault(msg.robot, msg)
        elif isinstance(msg, EventMsg) and robot is None:
            self.events.append(msg)  # the world's events (an agent's are its rejections)
        elif isinstance(msg, FaultMsg):
            self.faults.append(msg)

    @property
    def clock(self) -> str | None:
        """The world's clock, as its ``start`` event names it (``None``: not logged yet)."""
        for e in self.events:
            if e.kind == "start":
                return next((c for c in CLOCKS if f"clock {c}" in e.detail), None)
        return None

    def trajectory(self) -> Trajectory:
        """The per-tick arrays of the run, as ``platoon run`` wrote them, from the log.

        Ticks missing from a salvaged log stay NaN. ``fallback``, ``age`` and ``tainted``
        come from the world's ``state`` messages.
        """
        scn = self.scenario
        robots = tuple(r.id for r in scn.robots)
        traj = Trajectory.for_scenario(scn)
        T = traj.ticks
        for col, robot in enumerate(robots):
            for s in self.states.get(robot, []):
                if s.k > T:
                    continue
                traj.state[s.k, col] = (s.x, s.y, s.theta, s.v)
                if s.k < T and s.applied is not None and s.requested is not None:
                    traj.cmd[s.k, col] = s.applied
                    traj.requested[s.k, col] = s.requested
                    traj.fallback[s.k, col] = s.fallback
                    traj.age[s.k, col] = s.age
                    traj.tainted[s.k, col] = s.tainted
            answered: dict[int, CmdMsg] = {}
            for c in self.cmds.get(robot, []):
                if c.k < T:
                    answered.setdefault(c.k, c)
            for k in range(T):
                if np.isnan(traj.requested[k, col, 0]):
                    continue
                if traj.fallback[k, col] == FALLBACK_BRAKE:
                    traj.u[k, col] = traj.u_fb[k, col] = 0.0
                    continue
                # The applied command answers the measurement of tick k - age (held or not).
                c = answered.get(k - int(traj.age[k, col]))
                if c is not None:
                    traj.u[k, col] = c.cmd.u
                    traj.u_fb[k, col] = c.cmd.u_fb
        # What each agent received (a follower's lead_k is in its measurement) and sent.
        delivered = [m.meas for robot in robots for m in self.meas.get(robot, [])]
        # A measurement the channel biased is named by the fault event ("meas/<robot>").
        biased = {(f.link, f.msg_k) for f in self.faults if f.action == "corrupted"}
        traj.record_measurements(
            delivered,
            [m.lead_k for m in delivered],
            [(f"meas/{m.robot}", m.k) in biased for m in delivered],
        )
        traj.record_replies([c.cmd for robot in robots for c in self.cmds.get(robot, [])])
        fill_true_errors(scn, traj)
        return traj


@dataclass
class RecordedRun(RunMessages):
    """A run rebuilt from a log."""

    log: LogFile = field(kw_only=True)
    liveliness: list[dict[str, Any]] = field(default_factory=list)
    channels: dict[str, ChannelInfo] = field(default_factory=dict)

    @property
    def span_s(self) -> float:
        """Sim seconds between the first and last logged message."""
        times = [m.log_time for m in self.log.messages]
        return (max(times) - min(times)) / 1e9 if times else 0.0


def _scenario(log: LogFile, run: dict[str, Any]) -> Scenario:
    scn = parse_scenario(
        log.scenario_text, f"{log.path} (attachment {log.path.name}:scenario.toml)"
    )
    seed = run.get("seed")
    noise_free = bool(run.get("noise_free")) and not scn.sensors.is_noise_free
    if (seed is not None and seed != scn.sim.seed) or noise_free:
        scn = scn.with_overrides(seed=seed, noise_free=noise_free)
    return scn


def load_run(log: LogFile) -> RecordedRun:
    """Decode every message of a platoon log.

    Raises
    ------
    LogError
        The file is not a platoon log (no run metadata or scenario attachment).
    """
    meta = log.run
    run_id = meta.get("run")
    if not isinstance(run_id, str):
        raise LogError(f"{log.path}: the platoon.run metadata has no run id")
    rec = RecordedRun(log=log, run=run_id, scenario=_scenario(log, meta), keys=RunKeys(run_id))
    last_seq: dict[str, int] = {}
    for m in log.messages:
        info = rec.channels.get(m.topic)
        if info is None:
            info = rec.channels[m.topic] = ChannelInfo(topic=m.topic)
        info.count += 1
        info.first_ns = m.log_time if info.first_ns is None else min(info.first_ns, m.log_time)
        info.last_ns = m.log_time if info.last_ns is None else max(info.last_ns, m.log_time)
        where = route(m.topic, run_id)
        if where is None:
            continue  # not a key of this run's layout
        try:
            msg = decode(RECORD_TYPES[where.type], m.data, run=run_id, robot=where.robot)
        except ProtocolError:
            info.undecodable += 1
            continue
        seq = getattr(msg, "seq", None)
        if isinstance(seq, int):
            prev = last_seq.get(m.topic)
            if prev is None or seq <= prev:
                info.epochs += 1
            elif seq > prev + 1:
                info.gaps += seq - prev - 1
            last_seq[m.topic] = seq
        if isinstance(msg, LivelinessRecord):
            rec.liveliness.append({"key": m.topic, "alive": msg.alive, "t": m.log_time / 1e9})
        else:
            rec.add(msg, where.robot)
    return rec


def event_counts(rec: RecordedRun) -> dict[str, int]:
    """Number of events of each kind."""
    return dict(Counter(e.kind for e in rec.events))
