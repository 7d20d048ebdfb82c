"""The verdict's records: a check, a robot's results, the string section, the run's summary.

One set of typed records, produced by the verdict and used by the report, the plots, the
live view and the Python API; they become dicts only at a file's edge (``summary.json``,
:meth:`Summary.to_dict` and :meth:`Summary.from_dict`).
"""

from __future__ import annotations

from typing import Any

import msgspec

from platoon.tools.verdict.status import NOT_APPLICABLE, NOT_EVALUATED, PASSED

__all__ = [
    "CHECK_UNITS",
    "Assumption2Record",
    "Check",
    "DesignRecord",
    "HypothesesRecord",
    "RobotSummary",
    "SaturationRecord",
    "SlotDistance",
    "StringLink",
    "StringSection",
    "Summary",
]

#: The unit of each check's ``value`` and ``limit`` (docs/verdicts.md, "The checks").
CHECK_UNITS: dict[str, str] = {
    "certificate": "—",
    "conformance": "× rounding tolerance",
    "sensors": "× half the noise range",
    "plant": "× rounding tolerance",
    "lyapunov": "V / bound",
    "noise_bound": "‖e‖ (m, m/s)",
    "feedback_bound": "m/s²",
    "input_bound": "m/s²",
    "string_certificate": "error gain",
    "requirement": "robustness (the signal's unit)",
}


class Check(msgspec.Struct, frozen=True):
    """One check of a run: an entry of ``summary.json``'s ``checks`` (docs/outputs.md).

    ``status`` is ``"passed"``, ``"failed"``, ``"not evaluated"`` or ``"not applicable"``;
    ``value ≤ limit`` is what was enforced (a requirement: its robustness, no limit), on
    ``coverage`` of the run's steps; ``at`` is the sim time of the first violation. The
    last four fields are those of the checks that report more (``noise_bound``: the bound
    derived from the certified numbers and the limit at the run's last state;
    ``lyapunov``: the paper's norm envelope and ``κ(P)``), else None.
    """

    name: str
    robot: str
    status: str
    value: float | None
    limit: float | None
    coverage: float
    note: str = ""
    at: float | None = None
    certificate: float | None = None
    final_limit: float | None = None
    envelope_ratio: float | None = None
    kappa: float | None = None

    @property
    def passed(self) -> bool | None:
        """``True``/``False`` when evaluated, ``None`` when not (or not applicable)."""
        if self.status in (NOT_EVALUATED, NOT_APPLICABLE):
            return None
        return self.status == PASSED

    def to_dict(self) -> dict[str, Any]:
        """The ``summary.json`` form: every field, ``passed``, and the extras that are set."""
        out: dict[str, Any] = {
            "name": self.name,
            "robot": self.robot,
            "status": self.status,
            "passed": self.passed,
            "value": self.value,
            "limit": self.limit,
            "coverage": self.coverage,
            "at": self.at,
            "note": self.note,
        }
        for name in _EXTRAS:
            if (x := getattr(self, name)) is not None:
                out[name] = x
        return out


#: The fields only some checks set.
_EXTRAS = ("certificate", "final_limit", "envelope_ratio", "kappa")


class Assumption2Record(msgspec.Struct, frozen=True, kw_only=True):
    """A follower's predecessor's measured acceleration against its σ (theory.md §4)."""

    predecessor: str
    sigma: float
    max_predecessor_accel: float
    held_fraction: float


class SaturationRecord(msgspec.Struct, frozen=True, kw_only=True):
    """Ticks on which the world clipped ``|a|``, ``|ω|`` and ``|v|``, and their sum."""

    accel: int
    omega: int
    speed: int
    total: int


class HypothesesRecord(msgspec.Struct, frozen=True, kw_only=True):
    """Where a robot's hypotheses held: coverage, failed steps, the first windows (s)."""

    coverage: float
    failed_steps: dict[str, int]
    windows: list[list[float]]
    window_count: int


class DesignRecord(msgspec.Struct, frozen=True, kw_only=True):
    """What a robot's agent published: its design's name and its certificate, as it was
    sent (the verdict's own certification is in the robot's ``alpha``, ``eta``,
    ``noise_bound`` and its ``certificate`` check)."""

    method: str
    certificate: dict[str, Any]
    #: Whether that certificate says ``certified = true`` (never trusted by the verdict).
    claims_certified: bool = False


class RobotSummary(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's results (``summary.json``'s ``robots.<id>``, docs/outputs.md)."""

    role: str
    follows: str | None
    K: list[list[float | None]]
    P: list[list[float | None]]
    design: DesignRecord
    final_position_error: float | None
    final_velocity_error: float | None
    steady_state_position_error: float | None
    peak_position_error: float | None
    steady_state_error: float | None
    max_feedback_norm: float | None
    max_applied_feedback_norm: float | None
    max_u_norm: float | None
    max_accel_norm: float | None
    eta: float | None
    noise_bound: float | None
    alpha: float | None = None
    law: str | None = None
    saturations: SaturationRecord
    held_ticks: int
    braked_ticks: int
    max_command_age_ticks: int
    assumption2: Assumption2Record | None
    hypotheses: HypothesesRecord


class StringLink(msgspec.Struct, frozen=True, kw_only=True):
    """One follower's link of the chain: its errors, their ratios, its error gain."""

    robot: str
    follows: str
    peak_error: float | None
    steady_error: float | None
    peak_ratio: float | None
    steady_ratio: float | None
    certified_gain: float | None = None
    certified_frequency: float | None = None
    measured_gain: float | None = None
    measured_frequency: float | None = None
    delay_ticks: int = 0
    gain_note: str = ""


class SlotDistance(msgspec.Struct, frozen=True, kw_only=True):
    """A follower's distance from its ideal slot relative to the leader's reference, m."""

    peak: float | None
    steady: float | None
    final: float | None


class StringSection(msgspec.Struct, frozen=True, kw_only=True):
    """String stability along the chain (docs/verdicts.md)."""

    links: list[StringLink]
    slot_distance: dict[str, SlotDistance]
    chain_certified_gain: float | None = None
    chain_measured_gain: float | None = None


class LimitsRecord(msgspec.Struct, frozen=True, kw_only=True):
    """The actuator limits the world enforced (the scenario's ``[limits]``)."""

    accel: float
    omega: float
    speed: float


class FaultsSection(msgspec.Struct, frozen=True, kw_only=True):
    """The run's faults: the scheduled ``[[fault]]`` tables as written, and per link the
    channel's counts (:meth:`platoon.world.channel.Channel.counts`)."""

    scheduled: list[dict[str, Any]]
    links: dict[str, dict[str, int]]


class Summary(msgspec.Struct, frozen=True, kw_only=True):
    """A run's results and verdict: ``summary.json``, typed (docs/outputs.md).

    The fields are those every run has; ``extra`` holds what one mode adds (a distributed
    run's bus counters and start-up, a log's source, the in-process design time), which
    ``summary.json`` has at its top level. Build one with
    :func:`platoon.tools.verdict.summary.build_summary`; :meth:`to_dict` and
    :meth:`from_dict` are the file's edge.
    """

    scenario: str
    scenario_file: str
    seed: int
    mode: str
    dt: float
    ticks: int
    sim_time: float
    wall_time: float
    ticks_per_second: float | None
    noise_free: bool
    limits: LimitsRecord
    robots: dict[str, RobotSummary]
    checks: list[Check]
    verdict: str
    passed: bool
    failed_checks: list[str]
    not_verified: list[str]
    checks_evaluated: int
    string: StringSection | None
    faults: FaultsSection
    command: str | None = None
    extra: dict[str, Any] = msgspec.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The ``summary.json`` document: the fields, then ``extra``'s at the top level."""
        out: dict[str, Any] = {}
        for name in self.__struct_fields__:
            if name in ("extra", "checks", "command"):
                continue
            out[name] = msgspec.to_builtins(getattr(self, name))
        out["checks"] = [c.to_dict() for c in self.checks]
        out.update(self.extra)
        out["command"] = self.command
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Summary:
        """Type a ``summary.json`` document; keys it does not know go to ``extra``."""
        known = {k: v for k, v in data.items() if k in cls.__struct_fields__}
        extra = {k: v for k, v in data.items() if k not in cls.__struct_fields__}
        typed: Summary = msgspec.convert({**known, "extra": extra}, cls, strict=False)
        return typed

    def check(self, name: str, robot: str) -> Check | None:
        """The check ``name`` of ``robot`` (a requirement's name for ``requirement``)."""
        return next((c for c in self.checks if c.name == name and c.robot == robot), None)
