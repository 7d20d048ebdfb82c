"""The live view's Foxglove channels, and the messages they carry.

Every channel uses one of Foxglove's own schemas where one fits (the 3D panel's
``SceneUpdate``, ``PoseInFrame``, the log panel's ``Log``), else a JSON schema declared
here (error, command, checks), so the app can plot every field. All positions are in the
frame :data:`FRAME` (the world's x, y plane, z = 0).

==============================  =======================  ====================================
topic                           schema                   what
==============================  =======================  ====================================
``/platoon/scene``              ``foxglove.SceneUpdate``  every robot (an arrow along its
                                                         heading, its id), its target slot,
                                                         the formation's edges; paths so far
                                                         and the reference path
``/platoon/<robot>/pose``       ``foxglove.PoseInFrame``  the robot's pose, every tick
``/platoon/<robot>/error``      ``platoon.Error``        position error and its norm, m
``/platoon/<robot>/command``    ``platoon.Command``      requested and applied ``(a, ω)``,
                                                         the limits, the loss policy's action
``/platoon/checks``             ``platoon.Checks``       the verdict's checks on the ticks
                                                         received so far
``/platoon/events``             ``foxglove.Log``         the world's and agents' bus events,
                                                         agents joining and leaving
``/platoon/faults``             ``foxglove.Log``         every fault the channel model applied
==============================  =======================  ====================================
"""

from __future__ import annotations

import json
import math
from typing import Any

import foxglove
from foxglove.channels import LogChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from platoon.protocol.scenario import Scenario
from platoon.protocol.wire import EventMsg, FaultMsg, StateMsg
from platoon.tools.console import json_safe
from platoon.tools.verdict.records import Summary
from platoon.tools.verdict.status import NOT_VERIFIED
from platoon.tools.view.scene import Platoon, RobotView, reference_paths

__all__ = ["FRAME", "ViewChannels"]

#: The one frame every pose and entity is given in.
FRAME = "world"

#: Robot colours (matplotlib's tab10, as the figures use), cycled for larger platoons.
PALETTE = (
    (0.122, 0.467, 0.706),
    (1.000, 0.498, 0.055),
    (0.173, 0.627, 0.173),
    (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741),
    (0.549, 0.337, 0.294),
    (0.890, 0.467, 0.761),
    (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133),
    (0.090, 0.745, 0.812),
)

#: Sizes in the scene, m: a robot's arrow, its target's sphere, line widths, label height.
ARROW_M = 0.3
TARGET_M = 0.08
LINE_M = 0.02
LABEL_M = 0.12

_NUMBER = {"type": "number"}
_VEC = {"type": "array", "items": _NUMBER, "minItems": 2, "maxItems": 2}
_SCHEMAS: dict[str, dict[str, Any]] = {
    "platoon.Error": {
        "title": "platoon.Error",
        "description": "A robot's position error (position minus target), m",
        "type": "object",
        "properties": {
            "k": {"type": "integer"},
            "t": _NUMBER,
            "ex": _NUMBER,
            "ey": _NUMBER,
            "norm": _NUMBER,
        },
    },
    "platoon.Command": {
        "title": "platoon.Command",
        "description": "Requested and applied (a, omega), m/s^2 and rad/s, and the limits",
        "type": "object",
        "properties": {
            "k": {"type": "integer"},
            "t": _NUMBER,
            "a_requested": _NUMBER,
            "omega_requested": _NUMBER,
            "a_applied": _NUMBER,
            "omega_applied": _NUMBER,
            "a_limit": _NUMBER,
            "omega_limit": _NUMBER,
            "saturated": {"type": "boolean"},
            "fallback": {"type": "integer", "description": "0 new, 1 held, 2 braked"},
            "age": {"type": "integer"},
        },
    },
    "platoon.Checks": {
        "title": "platoon.Checks",
        "description": "The verdict's checks on the ticks received so far",
        "type": "object",
        "properties": {
            "k": {"type": "integer"},
            "t": _NUMBER,
            "final": {"type": "boolean", "description": "the view's last, at the end"},
            "complete": {
                "type": "boolean",
                "description": "every tick of a run the world ended was received",
            },
            "verdict": {"type": "string", "description": "NOT VERIFIED unless complete"},
            "so_far": {"type": "string", "description": "the checks on the ticks so far"},
            "checks": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "name": {"type": "string"},
                        "robot": {"type": "string"},
                        "status": {"type": "string"},
                        "value": {"type": ["number", "null"]},
                        "limit": {"type": ["number", "null"]},
                        "coverage": _NUMBER,
                    },
                },
            },
        },
    },
}


def _schema(name: str) -> foxglove.Schema:
    return foxglove.Schema(
        name=name, encoding="jsonschema", data=json.dumps(_SCHEMAS[name]).encode()
    )


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _color(i: int, alpha: float = 1.0) -> Color:
    r, g, b = PALETTE[i % len(PALETTE)]
    return Color(r=r, g=g, b=b, a=alpha)


def _pose(x: float, y: float, theta: float = 0.0) -> Pose:
    # A rotation by theta about z.
    return Pose(
        position=Vector3(x=x, y=y, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)),
    )


def _line(points: list[tuple[float, float]], color: Color, kind: Any = None) -> LinePrimitive:
    return LinePrimitive(
        type=kind or LinePrimitiveLineType.LineStrip,
        thickness=LINE_M,
        points=[Point3(x=x, y=y, z=0.0) for x, y in points],
        color=color,
    )


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class ViewChannels:
    """The view's channels in Foxglove context ``context``, for ``scenario``'s robots."""

    def __init__(self, context: foxglove.Context, scenario: Scenario) -> None:
        self.scenario = scenario
        self.limits = scenario.limits
        self.order = {r.id: i for i, r in enumerate(scenario.robots)}
        self.refs = reference_paths(scenario)
        self.scene = SceneUpdateChannel("/platoon/scene", context=context)
        self.pose = {
            r.id: PoseInFrameChannel(f"/platoon/{r.id}/pose", context=context)
            for r in scenario.robots
        }

        def json_channel(topic: str, schema: str) -> foxglove.Channel:
            return foxglove.Channel(
                topic, schema=_schema(schema), message_encoding="json", context=context
            )

        self.errors = {
            r.id: json_channel(f"/platoon/{r.id}/error", "platoon.Error") for r in scenario.robots
        }
        self.command = {
            r.id: json_channel(f"/platoon/{r.id}/command", "platoon.Command")
            for r in scenario.robots
        }
        self.checks = json_channel("/platoon/checks", "platoon.Checks")
        self.events = LogChannel("/platoon/events", context=context)
        self.faults = LogChannel("/platoon/faults", context=context)

    def all(self) -> list[Any]:
        """Every channel of the view."""
        per_robot = (*self.pose.values(), *self.errors.values(), *self.command.values())
        return [self.scene, *per_robot, self.checks, self.events, self.faults]

    def topics(self) -> dict[str, str]:
        """Every topic the view serves, and its schema name (what it advertises)."""
        return {c.topic(): c.schema_name() for c in self.all()}

    def watched(self) -> bool:
        """A client subscribes to at least one of the view's channels."""
        return any(c.has_sinks() for c in self.all())

    # ------------------------------------------------------------------ per tick

    def robot(self, s: StateMsg, log_time: int) -> None:
        """Publish robot ``s.robot``'s pose and command of tick ``s.k``."""
        rid = s.robot
        t = s.k * self.scenario.sim.dt
        if self.pose[rid].has_sinks():
            self.pose[rid].log(
                PoseInFrame(
                    timestamp=_stamp(log_time), frame_id=FRAME, pose=_pose(s.x, s.y, s.theta)
                ),
                log_time=log_time,
            )
        if self.command[rid].has_sinks() and s.applied is not None and s.requested is not None:
            self.command[rid].log(
                json_safe(
                    {
                        "k": s.k,
                        "t": t,
                        "a_requested": s.requested[0],
                        "omega_requested": s.requested[1],
                        "a_applied": s.applied[0],
                        "omega_applied": s.applied[1],
                        "a_limit": self.limits.accel,
                        "omega_limit": self.limits.omega,
                        "saturated": tuple(s.applied) != tuple(s.requested),
                        "fallback": s.fallback,
                        "age": s.age,
                    }
                ),
                log_time=log_time,
            )

    def error(self, r: RobotView, log_time: int) -> None:
        """Publish robot ``r``'s position error of its tick (its target is known)."""
        channel = self.errors[r.id]
        ex, ey = r.error
        if channel.has_sinks() and _finite(ex, ey):
            t = r.k * self.scenario.sim.dt
            channel.log(
                {"k": r.k, "t": t, "ex": ex, "ey": ey, "norm": math.hypot(ex, ey)},
                log_time=log_time,
            )

    def scene_update(self, platoon: Platoon, log_time: int, *, paths: bool) -> SceneUpdate:
        """The scene at the robots' newest states; ``paths`` adds the (larger) path entities.

        Entities persist in the app until replaced, so the paths can be refreshed less
        often than the robots.
        """
        stamp = _stamp(log_time)
        entities = []
        edges: list[tuple[float, float]] = []
        for rid, r in platoon.robots.items():
            i = self.order[rid]
            if not _finite(r.x, r.y, r.theta):
                continue
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=FRAME,
                    id=f"robot/{rid}",
                    arrows=[
                        ArrowPrimitive(
                            pose=_pose(r.x, r.y, r.theta),
                            shaft_length=0.6 * ARROW_M,
                            shaft_diameter=0.25 * ARROW_M,
                            head_length=0.4 * ARROW_M,
                            head_diameter=0.5 * ARROW_M,
                            color=_color(i),
                        )
                    ],
                    texts=[
                        TextPrimitive(
                            pose=_pose(r.x, r.y + ARROW_M),
                            billboard=True,
                            font_size=LABEL_M,
                            color=_color(i),
                            text=rid,
                        )
                    ],
                    metadata=[foxglove.messages.KeyValuePair(key="k", value=str(r.k))],
                )
            )
            tx, ty = r.target
            if _finite(tx, ty):
                entities.append(
                    SceneEntity(
                        timestamp=stamp,
                        frame_id=FRAME,
                        id=f"target/{rid}",
                        spheres=[
                            SpherePrimitive(
                                pose=_pose(tx, ty),
                                size=Vector3(x=TARGET_M, y=TARGET_M, z=TARGET_M),
                                color=_color(i, 0.5),
                            )
                        ],
                    )
                )
            lead = platoon.robots.get(r.follows) if r.follows is not None else None
            if lead is not None and _finite(lead.x, lead.y):
                edges += [(lead.x, lead.y), (r.x, r.y)]
        if edges:
            grey = Color(r=0.5, g=0.5, b=0.5, a=0.8)
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=FRAME,
                    id="formation",
                    lines=[_line(edges, grey, LinePrimitiveLineType.LineList)],
                )
            )
        if paths:
            for rid, r in platoon.robots.items():
                if len(r.path) >= 2:
                    entities.append(
                        SceneEntity(
                            timestamp=stamp,
                            frame_id=FRAME,
                            id=f"path/{rid}",
                            lines=[_line(r.path, _color(self.order[rid], 0.6))],
                        )
                    )
            black = Color(r=0.0, g=0.0, b=0.0, a=0.9)
            for rid, ref in self.refs.items():
                entities.append(
                    SceneEntity(
                        timestamp=stamp,
                        frame_id=FRAME,
                        id=f"reference/{rid}",
                        lines=[_line(ref, black)],
                    )
                )
        return SceneUpdate(entities=entities)

    # ------------------------------------------------------------------ events

    def event(self, msg: EventMsg, log_time: int, source: str) -> None:
        """A world or agent event as a log line (warnings for what went wrong)."""
        level = LogLevel.Info if msg.kind in _INFO_EVENTS else LogLevel.Warning
        robot = f" robot={msg.robot}" if msg.robot else ""
        self.events.log(
            Log(
                timestamp=_stamp(log_time),
                level=level,
                message=f"{msg.kind}{robot} k={msg.k}: {msg.detail}",
                name=source,
            ),
            log_time=log_time,
        )

    def note(self, text: str, log_time: int, *, warning: bool = False) -> None:
        """A line of the view's own (an agent joining or leaving) on the events channel."""
        level = LogLevel.Warning if warning else LogLevel.Info
        self.events.log(
            Log(timestamp=_stamp(log_time), level=level, message=text, name="view"),
            log_time=log_time,
        )

    def fault(self, msg: FaultMsg, log_time: int) -> None:
        """One fault the channel applied, as a log line."""
        detail = f" ({msg.detail})" if msg.detail else ""
        self.faults.log(
            Log(
                timestamp=_stamp(log_time),
                level=LogLevel.Warning,
                message=f"{msg.fault} {msg.action} {msg.link} k={msg.k} msg_k={msg.msg_k}{detail}",
                name="channel",
            ),
            log_time=log_time,
        )

    def publish_checks(
        self, summary: Summary, k: int, log_time: int, *, final: bool, complete: bool
    ) -> None:
        """The checks of a summary of the ticks received so far.

        ``verdict`` is the summary's only when ``complete`` (the view received every tick
        of a run the world ended); before that it is NOT VERIFIED, and ``so_far`` is what
        the checks say on the ticks received, which is not a guarantee.
        """
        self.checks.log(
            json_safe(
                {
                    "k": k,
                    "t": k * self.scenario.sim.dt,
                    "final": final,
                    "complete": complete,
                    "verdict": summary.verdict if complete else NOT_VERIFIED,
                    "so_far": summary.verdict,
                    "checks": [
                        {
                            "name": c.name,
                            "robot": c.robot,
                            "status": c.status,
                            "value": c.value,
                            "limit": c.limit,
                            "coverage": c.coverage,
                        }
                        for c in summary.checks
                    ],
                }
            ),
            log_time=log_time,
        )


#: Event kinds that report normal progress; every other kind is shown as a warning.
_INFO_EVENTS = frozenset({"start", "stop", "agent_joined", "agent_responsive", "live_fault"})
