"""The fault schema: ``[[fault]]`` entries of a scenario, and live faults.

A *link* fault acts on one robot's simulated radio link in one direction: ``meas``
carries the world's measurements to the agent, ``cmd`` carries the agent's commands back.
A *process* fault acts on the agent process itself (the launcher carries it out).
``docs/faults.md`` documents every kind; the world's channel model
(:mod:`platoon.world.channel`) implements them.

Times are sim seconds. A fault acts on the messages *sent* during ``[start, end)``,
rounded up to whole ticks (:func:`tick_of`); ``end`` omitted means to the end of the run.

Examples
--------
>>> from platoon.protocol.scenario import parse_fault
>>> f = parse_fault({"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.3})
>>> f.kind, f.p, f.start, f.end
('drop', 0.3, 0.0, None)
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Self

from pydantic import Field, Strict, model_validator

from platoon.protocol.constants import MAX_FAULT_TIME_S
from platoon.protocol.keys import SEGMENT_PATTERN
from platoon.protocol.schema_base import FieldError, FiniteFloat, SchemaModel

__all__ = [
    "ALL_ROBOTS",
    "LINKS",
    "LINK_KINDS",
    "PROCESS_KINDS",
    "BlackoutFault",
    "BurstFault",
    "CorruptFault",
    "DelayFault",
    "DropFault",
    "DuplicateFault",
    "Fault",
    "FreezeFault",
    "KillFault",
    "LinkFault",
    "ProcessFault",
    "ReorderFault",
    "fault_span_ticks",
    "tick_of",
    "ticks_of",
]

#: The two directions of a robot's link.
LINKS: tuple[str, ...] = ("meas", "cmd")
#: ``robot = "*"``: the fault applies to every robot, each link with its own streams.
ALL_ROBOTS = "*"
#: Tolerance of :func:`tick_of` against float round-off (``0.05 / 0.01 = 5.000000000000001``).
_TICK_EPS = 1e-9

#: Fields of a measurement that ``corrupt`` may hit, and of a command.
MEAS_FIELDS: tuple[str, ...] = ("pos.x", "pos.y", "vel.x", "vel.y", "theta", "v")
CMD_FIELDS: tuple[str, ...] = ("a", "omega")

Probability = Annotated[FiniteFloat, Field(ge=0.0, le=1.0)]
#: A time of a fault, s: finite, at most MAX_FAULT_TIME_S so that it counts in ticks.
Seconds = Annotated[FiniteFloat, Field(ge=0.0, le=MAX_FAULT_TIME_S)]
PositiveSeconds = Annotated[FiniteFloat, Field(gt=0.0, le=MAX_FAULT_TIME_S)]
RobotSel = Annotated[str, Strict(), Field(pattern=f"({SEGMENT_PATTERN[1:-1]}|\\*)")]


def fault_span_ticks(spec: Any, dt: float) -> tuple[int, int | None]:
    """``(first tick, end tick or None)`` of a fault's window, relative to its origin."""
    return tick_of(spec.start, dt), None if spec.end is None else tick_of(spec.end, dt)


def tick_of(t: float, dt: float) -> int:
    """The first tick at or after sim time ``t``: ``⌈t/dt⌉``, robust to round-off."""
    return max(0, math.ceil(t / dt - _TICK_EPS))


def ticks_of(duration: float, dt: float) -> int:
    """A duration in whole ticks, rounded up (a 50 ms delay at dt = 10 ms is 5 ticks)."""
    return tick_of(duration, dt)


class _Window(SchemaModel):
    robot: RobotSel
    start: Seconds = 0.0
    end: Seconds | None = None

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.end is not None and self.end <= self.start:
            raise FieldError("end", f"must be after start ({self.start!r}), got {self.end!r}")
        return self


class _Link(_Window):
    link: Literal["meas", "cmd"]


class DelayFault(_Link):
    """Latency: ``L = delay + jitter·X``, X uniform on [−1, 1] or standard normal, L ≥ 0.

    A message sent at tick ``k`` arrives at tick ``k + ⌈L/dt⌉`` (netem ``delay``).
    """

    kind: Literal["delay"]
    delay: Seconds
    jitter: Seconds = 0.0
    distribution: Literal["uniform", "normal"] = "uniform"


class DropFault(_Link):
    """Independent (Bernoulli) loss with probability ``p`` (netem ``loss random``)."""

    kind: Literal["drop"]
    p: Probability


class BurstFault(_Link):
    """Gilbert–Elliott loss, netem's ``loss gemodel p r 1-h 1-k``.

    ``p`` is good → bad, ``r`` bad → good; a message is lost with ``one_minus_k`` in the
    good state and ``one_minus_h`` in the bad one. The draws follow netem's order: first
    the transition, then the loss, with the probability of the state before it.
    """

    kind: Literal["burst"]
    p: Probability
    r: Probability
    one_minus_h: Probability = 1.0
    one_minus_k: Probability = 0.0


class BlackoutFault(_Link):
    """The link is down: every message sent in ``[start, end)`` is lost."""

    kind: Literal["blackout"]

    @model_validator(mode="after")
    def _has_end(self) -> Self:
        if self.end is None:
            raise FieldError("end", "required for a blackout (when the link comes back)")
        return self


class DuplicateFault(_Link):
    """With probability ``p`` a message is delivered twice (netem ``duplicate``)."""

    kind: Literal["duplicate"]
    p: Probability


class ReorderFault(_Link):
    """With probability ``p`` a message is held back ``lag`` s, so later ones overtake it."""

    kind: Literal["reorder"]
    p: Probability
    lag: PositiveSeconds


class CorruptFault(_Link):
    """With probability ``p`` a field of the payload is replaced by NaN or biased.

    ``mode = "nan"`` must be caught by the receiver's validation; ``mode = "bias"`` adds
    ``bias`` to ``field``, a plausible value that validation cannot catch.
    """

    kind: Literal["corrupt"]
    p: Probability = 1.0
    mode: Literal["nan", "bias"] = "nan"
    field: Annotated[str, Strict()]
    bias: FiniteFloat = 0.0

    @model_validator(mode="after")
    def _field(self) -> Self:
        fields = MEAS_FIELDS if self.link == "meas" else CMD_FIELDS
        if self.field not in fields:
            raise FieldError(
                "field",
                f"must be one of {', '.join(fields)} on link {self.link}, got {self.field!r}",
            )
        if self.mode == "bias" and self.bias == 0.0:
            raise FieldError("bias", "required (non-zero) with mode = 'bias'")
        if self.mode == "nan" and self.bias != 0.0:
            raise FieldError("bias", "only with mode = 'bias'")
        return self


class _Process(_Window):
    process: Literal["agent"] = "agent"


class KillFault(_Process):
    """SIGKILL the agent at ``start``; with ``restart_after``, start a new one that much later."""

    kind: Literal["kill"]
    restart_after: PositiveSeconds | None = None

    @model_validator(mode="after")
    def _no_end(self) -> Self:
        if self.end is not None:
            raise FieldError("end", "not used by kill (use restart_after)")
        return self


class FreezeFault(_Process):
    """SIGSTOP the agent at ``start`` and SIGCONT it at ``end``."""

    kind: Literal["freeze"]

    @model_validator(mode="after")
    def _has_end(self) -> Self:
        if self.end is None:
            raise FieldError("end", "required for a freeze (when the agent resumes)")
        return self


LinkFault = (
    DelayFault
    | DropFault
    | BurstFault
    | BlackoutFault
    | DuplicateFault
    | ReorderFault
    | CorruptFault
)
ProcessFault = KillFault | FreezeFault
Fault = Annotated[LinkFault | ProcessFault, Field(discriminator="kind")]

LINK_KINDS: tuple[str, ...] = (
    "delay",
    "drop",
    "burst",
    "blackout",
    "duplicate",
    "reorder",
    "corrupt",
)
PROCESS_KINDS: tuple[str, ...] = ("kill", "freeze")
