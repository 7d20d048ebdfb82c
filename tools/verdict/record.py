"""A check's result: the one record the verdict, the summary, the report and the API share."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from platoon.tools.verdict.status import NOT_APPLICABLE, NOT_EVALUATED, PASSED

__all__ = ["CHECK_UNITS", "Check"]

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


@dataclass(frozen=True)
class Check:
    """One entry of ``summary["checks"]``."""

    name: str
    robot: str
    status: str
    value: float | None
    limit: float | None
    coverage: float
    note: str = ""
    at: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool | None:
        """``True``/``False`` when evaluated, ``None`` when not (or not applicable)."""
        if self.status in (NOT_EVALUATED, NOT_APPLICABLE):
            return None
        return self.status == PASSED

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {
            "name": self.name,
            "robot": self.robot,
            "status": self.status,
            "passed": self.passed,
            "value": self.value,
            "limit": self.limit,
            "coverage": self.coverage,
            "at": self.at,
            "note": self.note,
            **self.extra,
        }
