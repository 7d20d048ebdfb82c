"""PASSED, FAILED or NOT VERIFIED: what a run's checks add up to.

- ``FAILED``: at least one check was evaluated and did not hold.
- ``PASSED``: every robot's design claims a guarantee the verdict certified itself,
  every check (the claims, the laws' conformance, the world's, the requirements) was
  evaluated on at least :data:`MIN_COVERAGE` of the run, and all held. A check that does
  not apply to a robot (``not applicable``) neither counts nor blocks.
- ``NOT VERIFIED``: otherwise. ``reasons`` names each claim that could not be evaluated
  (or only on too little of the run) and why, and each robot that claims nothing.

A check that was not evaluated is never a pass (docs/verdicts.md).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from platoon.tools.verdict.records import Check
from platoon.tools.verdict.status import (
    FAILED,
    NOT_APPLICABLE,
    NOT_EVALUATED,
    NOT_VERIFIED,
    VERDICT_FAILED,
    VERDICT_PASSED,
)

__all__ = ["MIN_COVERAGE", "VERDICTS", "Verdict", "decide"]

#: The verdicts, best first.
VERDICTS: tuple[str, ...] = (VERDICT_PASSED, NOT_VERIFIED, VERDICT_FAILED)

#: A claim counts as verified only if its check was evaluated on at least this fraction
#: of the run's steps: a guarantee checked on a sliver of the run (a follower whose
#: predecessor breaks Assumption 2 most of the time) is not a verified guarantee.
MIN_COVERAGE = 0.5


@dataclass(frozen=True)
class Verdict:
    """The verdict of a run and what it rests on."""

    status: str
    failed: tuple[str, ...]
    reasons: tuple[str, ...]
    evaluated: int

    @property
    def passed(self) -> bool:
        """Only ``PASSED`` passes."""
        return self.status == VERDICT_PASSED


def decide(checks: Iterable[Check], robots: Mapping[str, str | None]) -> Verdict:
    """Combine the checks of a run into its verdict.

    Parameters
    ----------
    checks : iterable of Check
        Every robot's checks (those not applicable count for nothing).
    robots : mapping
        Robot id → ``None`` if its design claims a guarantee, else why it claims none.
    """
    checks = [c for c in checks if c.status != NOT_APPLICABLE]
    failed = tuple(f"{c.name}:{c.robot}" for c in checks if c.status == FAILED)
    evaluated = sum(1 for c in checks if c.status != NOT_EVALUATED)
    reasons = [f"{rid}: {why}" for rid, why in robots.items() if why is not None]
    for c in checks:
        if c.status == NOT_EVALUATED:
            reasons.append(f"{c.name}:{c.robot} not evaluated: {c.note}")
        elif c.status != FAILED and c.coverage < MIN_COVERAGE:
            reasons.append(
                f"{c.name}:{c.robot} evaluated on only {c.coverage:.1%} of the run "
                f"(< {MIN_COVERAGE:.0%})"
            )
    if failed:
        status = VERDICT_FAILED
    elif reasons or evaluated == 0:
        status = NOT_VERIFIED
        if evaluated == 0 and not reasons:
            reasons.append("no guarantee was evaluated")
    else:
        status = VERDICT_PASSED
    return Verdict(status, failed, tuple(reasons), evaluated)
