"""The Zenoh key layout of a run. Every key of run ``<run>`` lives under ``platoon/<run>/``.

========================================  ===========  =====================================
key                                       direction    payload (:mod:`platoon.protocol.wire`)
========================================  ===========  =====================================
``platoon/<run>/meas/<robot>``            world→agent  ``meas``: one per tick per live robot
``platoon/<run>/cmd/<robot>``             agent→world  ``cmd``: one reply per ``meas``
``platoon/<run>/state/<robot>``           world→all    ``state``: ground truth per tick
``platoon/<run>/agent/<robot>/gains``     agent→all    ``gains``: K, P, certificate (put once,
                                                       and served by a queryable)
``platoon/<run>/events``                  world→all    ``event``: start, stop, deadline misses,
                                                       agents lost and joined, rejections
``platoon/<run>/agent/<robot>/events``    agent→all    ``event``: what agent ``<robot>``
                                                       rejected (one per message)
``platoon/<run>/scenario``                queryable    ``scenario``: the scenario text, served
                                                       by the world
``platoon/<run>/faults``                  world→all    ``fault``: each fault the channel model
                                                       applied (drops, delays, windows …)
``platoon/<run>/control/fault``           queryable    ``fault_ctl``: live faults, served by
                                                       the world (``platoon fault``)
``platoon/<run>/alive/world``             liveliness   the world is up
``platoon/<run>/alive/agent/<robot>``     liveliness   agent ``<robot>`` is up, gains solved
========================================  ===========  =====================================

Run ids and robot ids are single key segments: ``[A-Za-z0-9_-]``, 1–64 characters.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from typing import Final

from platoon.protocol.errors import PlatoonError

__all__ = [
    "PREFIX",
    "RUN_ID_PATTERN",
    "SCENARIO_ANY_RUN",
    "SEGMENT_PATTERN",
    "KeyLayoutError",
    "Route",
    "RunKeys",
    "check_run_id",
    "route",
]

PREFIX: Final[str] = "platoon"
#: A run id or robot id: one key segment, safe in Zenoh key expressions and file names.
SEGMENT_PATTERN: Final[str] = r"^[A-Za-z0-9_-]{1,64}$"
RUN_ID_PATTERN: Final[str] = SEGMENT_PATTERN
_SEGMENT = re.compile(SEGMENT_PATTERN)


class KeyLayoutError(PlatoonError, ValueError):
    """A run id or robot id that cannot be a key segment."""


def check_run_id(run: str) -> str:
    """Return ``run`` if it is a valid run id, else raise :class:`KeyLayoutError`."""
    if not isinstance(run, str) or not _SEGMENT.fullmatch(run):
        raise KeyLayoutError(f"run id {run!r} must match {RUN_ID_PATTERN}")
    return run


@dataclass(frozen=True, slots=True)
class RunKeys:
    """The keys of one run."""

    run: str

    def __post_init__(self) -> None:
        check_run_id(self.run)

    @property
    def root(self) -> str:
        """``platoon/<run>``."""
        return f"{PREFIX}/{self.run}"

    @property
    def everything(self) -> str:
        """``platoon/<run>/**``: every key of the run (for recorders and viewers)."""
        return f"{self.root}/**"

    def meas(self, robot: str) -> str:
        """World → agent measurements of ``robot``."""
        return f"{self.root}/meas/{robot}"

    def cmd(self, robot: str) -> str:
        """Agent → world commands of ``robot``."""
        return f"{self.root}/cmd/{robot}"

    @property
    def cmd_all(self) -> str:
        """Every robot's command key."""
        return f"{self.root}/cmd/*"

    @property
    def meas_all(self) -> str:
        """Every robot's measurement key."""
        return f"{self.root}/meas/*"

    def state(self, robot: str) -> str:
        """Ground truth of ``robot``."""
        return f"{self.root}/state/{robot}"

    def gains(self, robot: str) -> str:
        """``robot``'s gains and certificate."""
        return f"{self.root}/agent/{robot}/gains"

    def agent_events(self, robot: str) -> str:
        """Agent ``robot``'s own events (the messages it rejected)."""
        return f"{self.root}/agent/{robot}/events"

    @property
    def gains_all(self) -> str:
        """Every robot's gains key."""
        return f"{self.root}/agent/*/gains"

    @property
    def events(self) -> str:
        """World events."""
        return f"{self.root}/events"

    @property
    def faults(self) -> str:
        """Every fault the world's channel model applied (one message each)."""
        return f"{self.root}/faults"

    @property
    def control_fault(self) -> str:
        """The world's queryable for live faults (``platoon fault``)."""
        return f"{self.root}/control/fault"

    @property
    def scenario(self) -> str:
        """The world's scenario queryable."""
        return f"{self.root}/scenario"

    @property
    def alive_world(self) -> str:
        """The world's liveliness token."""
        return f"{self.root}/alive/world"

    def alive_agent(self, robot: str) -> str:
        """Agent ``robot``'s liveliness token."""
        return f"{self.root}/alive/agent/{robot}"

    @property
    def alive_recorder(self) -> str:
        """The recorder's liveliness token."""
        return f"{self.root}/alive/recorder"

    @property
    def alive_agents(self) -> str:
        """Every agent's liveliness token."""
        return f"{self.root}/alive/agent/*"

    def last_segment(self, key: str) -> str:
        """The robot id at the end of ``meas``/``cmd``/``state``/``alive`` keys."""
        return key.rsplit("/", 1)[-1]

    def gains_robot(self, key: str) -> str:
        """The robot id of a gains key ``.../agent/<robot>/gains``."""
        return key.rsplit("/", 2)[-2]


#: Wildcard over every run's scenario queryable, for agents that are given no run id.
SCENARIO_ANY_RUN: Final[str] = f"{PREFIX}/*/scenario"


@dataclass(frozen=True, slots=True)
class Route:
    """What a key of a run carries: its message type, and the robot it names (if any).

    ``type`` is a wire message type (:data:`platoon.protocol.wire.MESSAGE_TYPES`) or
    ``liveliness`` for the recorder's record of a token (``alive/...`` keys).
    """

    type: str
    robot: str | None = None


#: Distinct (key, run) pairs :func:`route` remembers: a run has a few keys per robot, and
#: a log tool or the live view routes every message (a bound, since keys come off the bus).
ROUTE_CACHE_SIZE: Final[int] = 4096


@functools.lru_cache(maxsize=ROUTE_CACHE_SIZE)
def route(key: str, run: str) -> Route | None:
    """The message type that key ``key`` of run ``run`` carries; None for any other key.

    This is the one table from key to message (docs/protocol.md, "Keys"); the log loader
    (:mod:`platoon.tools.log.session`) and export use it. Results are cached: a pure
    function of its two strings, and :class:`Route` is immutable.
    """
    prefix = f"{PREFIX}/{run}/"
    if not key.startswith(prefix):
        return None
    parts = key[len(prefix) :].split("/")
    if not all(_SEGMENT.fullmatch(p) for p in parts):
        return None
    match parts:
        case ["meas" | "cmd" | "state" as kind, robot]:
            return Route(kind, robot)
        case ["agent", robot, "gains"]:
            return Route("gains", robot)
        case ["agent", robot, "events"]:
            return Route("event", robot)
        case ["events"]:
            return Route("event")
        case ["faults"]:
            return Route("fault")
        case ["scenario"]:
            return Route("scenario")
        case ["alive", *_rest] if _rest:
            return Route("liveliness")
    return None
