"""A check's result: the one record the verdict, the summary, the report and the API share."""

from __future__ import annotations

from typing import Any

import msgspec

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
