"""The names of check statuses and verdicts, defined once (docs/verdicts.md).

No imports: the exit-status table (:mod:`platoon.tools.exits`) reads them without loading
the checks' numerical stack.
"""

from __future__ import annotations

from typing import Final

__all__ = [
    "FAILED",
    "NOT_APPLICABLE",
    "NOT_EVALUATED",
    "NOT_VERIFIED",
    "PASSED",
    "VERDICT_FAILED",
    "VERDICT_PASSED",
]

#: A check's ``status``: evaluated and held, evaluated and violated, not evaluated, or not
#: applicable (law conformance for a robot that runs its own law): neither a pass nor a
#: reason for NOT VERIFIED.
PASSED: Final[str] = "passed"
FAILED: Final[str] = "failed"
NOT_EVALUATED: Final[str] = "not evaluated"
NOT_APPLICABLE: Final[str] = "not applicable"

#: A run's ``verdict``.
VERDICT_PASSED: Final[str] = "PASSED"
VERDICT_FAILED: Final[str] = "FAILED"
NOT_VERIFIED: Final[str] = "NOT VERIFIED"
