"""The names of check statuses and verdicts, defined once (docs/verdicts.md).

No imports: the exit-status table (:mod:`platoon.tools.exits`) reads them without loading
the checks' numerical stack.
"""

from __future__ import annotations

from typing import Final

__all__ = ["FAILED", "NOT_EVALUATED", "NOT_VERIFIED", "PASSED", "VERDICT_FAILED", "VERDICT_PASSED"]

#: A check's ``status``: evaluated and held, evaluated and violated, or not evaluated.
PASSED: Final[str] = "passed"
FAILED: Final[str] = "failed"
NOT_EVALUATED: Final[str] = "not evaluated"

#: A run's ``verdict``.
VERDICT_PASSED: Final[str] = "PASSED"
VERDICT_FAILED: Final[str] = "FAILED"
NOT_VERIFIED: Final[str] = "NOT VERIFIED"
