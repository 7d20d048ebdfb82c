"""The fault schema: ``[[fault]]`` entries of a scenario, and live faults.

A *link* fault acts on one robot's simulated radio link in one direction: ``meas``
carries the world's measurements to the agent, ``cmd`` carries the agent's commands back.
A *process* fault acts on the agent process itself (the launcher carries it out).
``docs/faults.md`` documents every kind; the world's channel model
(:mod:`platoon.world.channel`) implements them.

Times are sim seconds. A fault acts on the messages *sent* during ``[start, end)``,
rounded up to whole ticks (:func:`tick_of`); ``end`` omitted means to the end of the run.

Values as netem users type them
-------------------------------
Every time may also be a string with one of tc's units (``"30ms"``, ``"1.5s"``,
``"250us"``), and every probability a percentage (``"2%"``); plain numbers stay seconds
and fractions. :func:`parse_duration` and :func:`parse_probability` are the one parser of
both, used by the schema below and by ``platoon fault``'s options. netem's ``loss`` names
our ``drop`` (:data:`KIND_ALIASES`); what netem has and we do not is refused by name
(:data:`NETEM_UNSUPPORTED`). docs/faults.md has the whole mapping.

Examples
--------
>>> from platoon.protocol.scenario import parse_fault
>>> f = parse_fault({"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.3})
>>> f.kind, f.p, f.start, f.end
('drop', 0.3, 0.0, None)
>>> g = parse_fault({"link": "cmd", "robot": "f1", "kind": "loss", "p": "2%", "end": "1.5s"})
>>> g.kind, g.p, g.end
('drop', 0.02, 1.5)
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from decimal import Decimal, InvalidOperation, Overflow, localcontext
from typing import Annotated, Any, Final, Literal, Self

from pydantic import BeforeValidator, Field, Strict, model_validator

from platoon.protocol.constants import FAULT_NAME_CHARS, MAX_FAULT_TIME_S
from platoon.protocol.errors import ScenarioError
from platoon.protocol.keys import SEGMENT_PATTERN
from platoon.protocol.schema_base import FieldError, FiniteFloat, SchemaModel

__all__ = [
    "ALL_ROBOTS",
    "DURATION_UNITS",
    "FAULT_NAME_PATTERN",
    "KIND_ALIASES",
    "LINKS",
    "LINK_KINDS",
    "NETEM_UNSUPPORTED",
    "PROCESS_KINDS",
    "WHERE_AND_WHEN",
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
    "live_fault_name",
    "netem_unsupported",
    "parse_duration",
    "parse_probability",
    "scheduled_fault_name",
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

RobotSel = Annotated[str, Strict(), Field(pattern=f"({SEGMENT_PATTERN[1:-1]}|\\*)")]

#: A fault's name: letters, digits, '_' and '-' (no ':' or space, so a reply's
#: ``<name>: ...`` detail splits unambiguously).
FAULT_NAME_PATTERN: Final[str] = f"^[A-Za-z0-9_-]{{1,{FAULT_NAME_CHARS}}}$"

#: The fields of a ``[[fault]]`` that say which fault, where and when; the others are its
#: parameters (``p``, ``delay``, ...).
WHERE_AND_WHEN: Final[frozenset[str]] = frozenset(
    {"name", "kind", "robot", "link", "process", "start", "end"}
)
FaultName = Annotated[str, Strict(), Field(pattern=FAULT_NAME_PATTERN)]

# --------------------------------------------------------------------------- units

#: tc's time units (iproute2 ``get_time``: case-insensitive) and their size in seconds.
DURATION_UNITS: Final[dict[str, str]] = {
    "s": "1",
    "sec": "1",
    "secs": "1",
    "ms": "0.001",
    "msec": "0.001",
    "msecs": "0.001",
    "us": "0.000001",
    "usec": "0.000001",
    "usecs": "0.000001",
}
_VALUE = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z%]*)\s*")
#: Longest rendering of a refused value in an error message.
_SHOW_CHARS = 40


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= _SHOW_CHARS else text[: _SHOW_CHARS - 3] + "..."


def _number(value: object) -> float:
    """A plain number as a float, or the reason it is not one."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"must be a number, got {_show(value)}")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond the largest double
        x = math.inf
    if math.isnan(x):
        raise ScenarioError(f"must be a finite number, got {_show(value)}")
    return x


def _scaled(text: str, scale: str) -> float:
    """``text × scale`` rounded once to the nearest double: ``"30"`` ms is exactly 0.03."""
    with localcontext() as ctx:
        ctx.prec = 80  # exact for any number a person types; float() then rounds once
        try:
            return float(Decimal(text) * Decimal(scale))
        except Overflow:  # beyond Decimal's exponents ("1e999999999ms"): the range checks refuse
            return -math.inf if text.lstrip().startswith("-") else math.inf
        except InvalidOperation:  # pragma: no cover - the pattern admits only numbers
            raise ScenarioError(f"not a number: {_show(text)}") from None


def parse_duration(value: object, *, positive: bool = False) -> float:
    """A fault's time in seconds: a plain number of seconds, or a string with a tc unit.

    The units are tc's (:data:`DURATION_UNITS`: ``us``, ``ms``, ``s`` and their ``usec``,
    ``msec``, ``sec`` spellings, any case); ``"30ms"`` is exactly ``0.03``, the double
    nearest to the decimal value. A string without a unit means seconds, like a number.
    The result is finite, at least 0 (more than 0 with ``positive``) and at most
    :data:`~platoon.protocol.constants.MAX_FAULT_TIME_S`.

    Raises
    ------
    ScenarioError
        What is wrong with the value, naming it (the caller names the field).

    Examples
    --------
    >>> parse_duration("30ms"), parse_duration("1.5s"), parse_duration("250us")
    (0.03, 1.5, 0.00025)
    >>> parse_duration(0.05)
    0.05
    """
    if isinstance(value, str):
        m = _VALUE.fullmatch(value)
        unit = m.group(2).lower() if m else ""
        if m is None or (unit and unit not in DURATION_UNITS):
            raise ScenarioError(
                f"{_show(value)} is not a duration: give seconds (0.03) or a number with "
                "a unit us, ms or s ('30ms')"
            )
        x = _scaled(m.group(1), DURATION_UNITS.get(unit, "1"))
    else:
        x = _number(value)
    if positive and not x > 0.0:
        raise ScenarioError(f"must be > 0, got {_show(value)}")
    if x < 0.0:
        raise ScenarioError(f"must be >= 0, got {_show(value)}")
    if x > MAX_FAULT_TIME_S:
        raise ScenarioError(f"must be <= {MAX_FAULT_TIME_S:g}, got {_show(value)}")
    return x


def parse_probability(value: object) -> float:
    """A probability: a plain fraction in [0, 1], or a percentage string ``"2%"``.

    ``"2%"`` is exactly ``0.02``, the double nearest to the decimal value. A string
    without ``%`` is a fraction, like a number (unlike netem, where a bare number is a
    percentage).

    Raises
    ------
    ScenarioError
        What is wrong with the value, naming it (the caller names the field).

    Examples
    --------
    >>> parse_probability("2%"), parse_probability("0.5%"), parse_probability(0.3)
    (0.02, 0.005, 0.3)
    """
    if isinstance(value, str):
        m = _VALUE.fullmatch(value)
        unit = m.group(2) if m else ""
        if m is None or unit not in ("", "%"):
            raise ScenarioError(
                f"{_show(value)} is not a probability: give a fraction (0.02) or a "
                "percentage ('2%')"
            )
        x = _scaled(m.group(1), "0.01" if unit == "%" else "1")
        top = "100%" if unit == "%" else "1"
    else:
        x = _number(value)
        top = "1"
    if x < 0.0:
        raise ScenarioError(f"must be >= 0, got {_show(value)}")
    if x > 1.0:
        hint = ""
        if top == "1" and x <= 100.0:
            # netem reads a bare number as a percentage: say how to write one here.
            hint = f" (a fraction; for a percentage write '{value}%')"
        raise ScenarioError(f"must be <= {top}, got {_show(value)}{hint}")
    return x


def _schema_value(parse: Any) -> BeforeValidator:
    """The schema's hook for ``parse``: a number or a string; anything else is left to
    the strict float check, whose message names its type (a boolean, an array)."""

    def check(value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            return value
        return parse(value)

    return BeforeValidator(check)


Probability = Annotated[FiniteFloat, _schema_value(parse_probability)]
#: A time of a fault, s: finite, at most MAX_FAULT_TIME_S so that it counts in ticks.
Seconds = Annotated[FiniteFloat, _schema_value(parse_duration)]
PositiveSeconds = Annotated[FiniteFloat, _schema_value(lambda v: parse_duration(v, positive=True))]

# --------------------------------------------------------------------------- netem names

#: netem's names of our kinds: ``loss`` (``loss random``) is our ``drop``.
KIND_ALIASES: Final[dict[str, str]] = {"loss": "drop"}

#: What netem has and platoon does not model: a ``[[fault]]`` key or a ``platoon fault``
#: option of one of these names is refused with the reason, never ignored.
NETEM_UNSUPPORTED: Final[dict[str, str]] = {
    "rate": "the simulated link has no bandwidth model",
    "slot": "the simulated link sends every message at its tick (no slots)",
    "limit": "the simulated link has no queue limit",
    "correlation": "every fault draws independently for each message "
    "(kind = 'burst' gives correlated loss)",
    "gap": "reorder holds chosen messages back by lag; it has no gap",
    "ecn": "the bus carries no ECN marks",
}


def netem_unsupported(option: str) -> str:
    """Why netem's ``option`` (a key of :data:`NETEM_UNSUPPORTED`) is refused, one line."""
    return f"netem's {option} is not supported: {NETEM_UNSUPPORTED[option]}"


def _netem_names(data: Any) -> Any:
    """Map netem's kind names onto ours, and refuse netem's options we do not model."""
    if not isinstance(data, Mapping):
        return data
    for key in data:
        if key in NETEM_UNSUPPORTED:
            raise FieldError(key, netem_unsupported(key))
    kind = data.get("kind")
    if isinstance(kind, str) and kind in KIND_ALIASES:
        return {**data, "kind": KIND_ALIASES[kind]}
    return data


# --------------------------------------------------------------------------- names


def scheduled_fault_name(spec: Any, index: int) -> str:
    """The name of the scenario's ``[[fault]]`` number ``index``: its own, or ``fault-<index>``."""
    return getattr(spec, "name", None) or f"fault-{index}"


def live_fault_name(spec: Any, n: int) -> str:
    """The generated name of a live fault: ``<kind>-<link>-<robot>-<n>`` (``*``: ``all``)."""
    robot = "all" if spec.robot == ALL_ROBOTS else spec.robot
    return f"{spec.kind}-{spec.link}-{robot}-{n}"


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
    #: Its name, for ``platoon fault --list`` and ``--remove``; default
    #: :func:`scheduled_fault_name` in a scenario, :func:`live_fault_name` live.
    name: FaultName | None = None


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
Fault = Annotated[
    LinkFault | ProcessFault, Field(discriminator="kind"), BeforeValidator(_netem_names)
]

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
