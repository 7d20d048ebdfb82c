"""The requirement schema: ``[[requirement]]`` entries of a scenario (docs/scenarios.md).

A requirement states what the task needs, whatever the theorems promise: a bound on the
robots' position errors after a settling time, a least distance between robots, a bound on
their inputs or speeds, or any Signal Temporal Logic formula over the run's signals. The
verdict monitors each as an STL formula (:mod:`platoon.tools.verdict.requirements`, with
rtamt) and reports its robustness; a requirement whose robustness is negative is FAILED.

Times are sim seconds from the start of the run. Each kind is a formula over one signal:

================  ===============================================  =========================
kind              formula                                          signal
================  ===============================================  =========================
``position_error``  ``always[after:until](position_error <= max)``   max over ``robots`` of
                                                                   ``‖e_p‖``, m
``min_distance``  ``always[after:until](min_distance >= min)``     least distance between
                                                                   two of ``robots``, m
``input``         ``always[after:until](input <= max)``            max of the applied
                                                                   ``‖M(θ,v)(a, ω)‖``, m/s²
``speed``         ``always[after:until](speed <= max)``            max of ``|v|``, m/s
``stl``           ``formula`` as written                           the run's signals
                                                                   (docs/scenarios.md)
================  ===============================================  =========================

Examples
--------
>>> from platoon.protocol.requirements import parse_requirement
>>> r = parse_requirement({"kind": "position_error", "max": 0.02, "after": 30.0})
>>> r.formula(60.0)
'always[30:60](position_error <= 0.02)'
"""

from __future__ import annotations

import logging
import re
import sys
import types
import warnings
from typing import Annotated, Any, Final, Literal

from pydantic import Field, Strict, TypeAdapter, ValidationError

from platoon.protocol.errors import ScenarioError
from platoon.protocol.schema_base import FieldError, NonNegativeFloat, PositiveFloat, SchemaModel

__all__ = [
    "REQUIREMENT_NAME_PATTERN",
    "ROBOT_SIGNALS",
    "SIGNAL_PATTERN",
    "InputRequirement",
    "MinDistanceRequirement",
    "PositionErrorRequirement",
    "Requirement",
    "SpeedRequirement",
    "StlRequirement",
    "import_rtamt",
    "parse_requirement",
    "requirement_name",
]

#: A requirement's name: it names its check (``requirement:<name>``).
REQUIREMENT_NAME_PATTERN: Final[str] = r"^[A-Za-z0-9_.-]{1,64}$"
#: The per-robot signals an ``stl`` formula may name, ``<signal>_<robot>`` (the robot's
#: id with ``-`` written ``_``): ``‖e_p‖`` (m), ``‖e‖``, ``|v|`` (m/s) and the applied
#: ``‖M(θ,v)(a, ω)‖`` (m/s²); and ``min_distance``, the least distance between two robots.
ROBOT_SIGNALS: Final[tuple[str, ...]] = ("position_error", "error", "speed", "input")
SIGNAL_PATTERN: Final[str] = (
    r"\b(?:(?:" + "|".join(ROBOT_SIGNALS) + r")_[A-Za-z0-9_]+|min_distance)\b"
)

_Name = Annotated[str, Strict(), Field(pattern=REQUIREMENT_NAME_PATTERN)]


def _number(x: float) -> str:
    """``x`` as an STL literal: its shortest round-trip repr."""
    return repr(float(x)) if not float(x).is_integer() else str(int(x))


class _Window(SchemaModel):
    """When and to whom a requirement applies.

    Attributes
    ----------
    name : str or None
        Its name (default: ``<kind>`` with its index if several share it).
    robots : tuple of str or None
        The robots it constrains (default: every robot).
    after : float
        From this sim time on, s (a settling time; default 0).
    until : float or None
        Up to this sim time, s (default: the end of the run).
    """

    name: _Name | None = None
    robots: tuple[Annotated[str, Strict()], ...] | None = None
    after: NonNegativeFloat = 0.0
    until: PositiveFloat | None = None

    def window(self, duration: float) -> str:
        """The STL interval ``[after:until]`` (``until`` clipped to the run)."""
        end = duration if self.until is None else min(self.until, duration)
        return f"[{_number(self.after)}:{_number(max(end, self.after))}]"

    def check_window(self, duration: float) -> None:
        """Raise :class:`FieldError` if the window is empty.

        A window that begins after the run's end is not an error (a run shortened to look
        at its start): the requirement is then not evaluated, and the verdict says so.
        """
        if self.until is not None and self.until <= self.after:
            raise FieldError("until", f"must be after 'after' ({self.after:g} s)")


class PositionErrorRequirement(_Window):
    """The robots' position errors ``‖e_p‖`` stay at most ``max`` (m) in the window."""

    kind: Literal["position_error"]
    max: PositiveFloat

    def formula(self, duration: float) -> str:
        return f"always{self.window(duration)}(position_error <= {_number(self.max)})"


class MinDistanceRequirement(_Window):
    """No two of the robots come closer than ``min`` (m) in the window (no collision)."""

    kind: Literal["min_distance"]
    min: PositiveFloat

    def formula(self, duration: float) -> str:
        return f"always{self.window(duration)}(min_distance >= {_number(self.min)})"


class InputRequirement(_Window):
    """The robots' applied Cartesian accelerations stay at most ``max`` (m/s²)."""

    kind: Literal["input"]
    max: PositiveFloat

    def formula(self, duration: float) -> str:
        return f"always{self.window(duration)}(input <= {_number(self.max)})"


class SpeedRequirement(_Window):
    """The robots' speeds ``|v|`` stay at most ``max`` (m/s)."""

    kind: Literal["speed"]
    max: PositiveFloat

    def formula(self, duration: float) -> str:
        return f"always{self.window(duration)}(speed <= {_number(self.max)})"


class StlRequirement(SchemaModel):
    """Any STL formula over the run's signals (:data:`SIGNAL_PATTERN`), as rtamt reads it.

    Attributes
    ----------
    name : str
        Its name (required: the formula says nothing a default could be made of).
    formula : str
        The formula, e.g. ``"always[20:60](position_error_f1 <= 0.05)"``; time bounds in
        sim seconds.
    """

    kind: Literal["stl"]
    name: _Name
    text: Annotated[str, Strict(), Field(alias="formula", min_length=1, max_length=2000)]

    def formula(self, duration: float) -> str:
        return self.text

    def signals(self) -> tuple[tuple[str, str | None], ...]:
        """The signals the formula uses: ``(name, robot as written)`` (robot None for
        ``min_distance``)."""
        out = []
        for name in dict.fromkeys(re.findall(SIGNAL_PATTERN, self.text)):
            # "position_error_f1" is position_error of f1, not error of "f1" after "position".
            kind = max(
                (k for k in ROBOT_SIGNALS if name.startswith(k + "_")), key=len, default=None
            )
            out.append((name, None if kind is None else name[len(kind) + 1 :]))
        return tuple(out)

    def check_window(self, duration: float) -> None:
        """The formula must parse (rtamt's parser, its signals declared as floats)."""
        spec = import_rtamt().StlDiscreteTimeSpecification()
        for name, _ in self.signals():
            spec.declare_var(name, "float")
        spec.spec = self.text
        root = logging.getLogger()
        quiet = logging.Filter("rtamt-parse")  # rtamt warns on the root logger of undeclared names
        root.addFilter(quiet)
        try:
            spec.parse()
        except KeyError as exc:  # a name rtamt was not given: no signal of the run
            raise FieldError(
                "formula",
                f"{exc.args[0]!r} is no signal of the run (the signals: "
                f"{', '.join(s + '_<robot>' for s in ROBOT_SIGNALS)}, min_distance)",
            ) from None
        except Exception as exc:  # rtamt raises its own and ANTLR's errors: report any
            text = (str(exc).strip().splitlines() or [""])[0]
            raise FieldError(
                "formula", f"rtamt cannot parse it: {type(exc).__name__}: {text}"
            ) from None
        finally:
            root.removeFilter(quiet)


#: One ``[[requirement]]`` table, chosen by ``kind``.
Requirement = Annotated[
    PositionErrorRequirement
    | MinDistanceRequirement
    | InputRequirement
    | SpeedRequirement
    | StlRequirement,
    Field(discriminator="kind"),
]


def import_rtamt() -> Any:
    """rtamt, imported on first use (0.06 s; only scenarios with requirements pay it).

    Its generated STL parser imports ``typing.io``, which Python deprecates (a warning on
    every import, silenced here) and removed in 3.13; there the module is provided from
    :mod:`typing`, which holds the same names.
    """
    if "typing.io" not in sys.modules:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            try:
                import typing.io
            except ImportError:
                shim = types.ModuleType("typing.io")
                shim.IO, shim.TextIO, shim.BinaryIO = typing.IO, typing.TextIO, typing.BinaryIO  # type: ignore[attr-defined]
                sys.modules["typing.io"] = shim
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import rtamt
    return rtamt


_ADAPTER: TypeAdapter[Requirement] = TypeAdapter(Requirement)


def requirement_name(q: Requirement, index: int, all_of: tuple[Requirement, ...]) -> str:
    """``q``'s name: its own, or its kind, with its index when several unnamed share it."""
    if q.name is not None:
        return q.name
    same = [r for r in all_of if r.name is None and r.kind == q.kind]
    return q.kind if len(same) == 1 else f"{q.kind}-{index}"


def parse_requirement(data: dict[str, Any], source: str = "requirement") -> Requirement:
    """Validate one requirement given as a mapping (a ``[[requirement]]`` table).

    Raises
    ------
    ScenarioError
        Naming the first field that is wrong.
    """
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "requirement"
        raise ScenarioError(f"{source}: {where}: {first['msg']}") from None
