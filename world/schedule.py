"""The process faults of a scenario as per-tick actions (``kill``, ``restart``, ``freeze``,
``thaw``), shared by the world process, which asks the launcher to carry them out, and by
the in-process reference, which models their effect (the agent does not answer)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from platoon.protocol.faults import FreezeFault, KillFault, tick_of

__all__ = ["ProcessAction", "process_actions"]


@dataclass(frozen=True, slots=True)
class ProcessAction:
    """At tick ``k``, do ``action`` to ``robot``'s agent."""

    k: int
    robot: str
    action: str  # "kill", "restart", "freeze", "thaw"


def process_actions(faults: Iterable[Any], dt: float, ticks: int) -> dict[int, list[ProcessAction]]:
    """The process faults among ``faults``, by tick (only ticks before the end of the run)."""
    out: dict[int, list[ProcessAction]] = defaultdict(list)

    def add(k: int, robot: str, action: str) -> None:
        if k < ticks:
            out[k].append(ProcessAction(k, robot, action))

    for f in faults:
        if isinstance(f, KillFault):
            k = tick_of(f.start, dt)
            add(k, f.robot, "kill")
            if f.restart_after is not None:
                add(k + tick_of(f.restart_after, dt), f.robot, "restart")
        elif isinstance(f, FreezeFault):
            add(tick_of(f.start, dt), f.robot, "freeze")
            add(tick_of(f.end, dt), f.robot, "thaw")  # type: ignore[arg-type]
    # Within a tick, what ends (thaw, restart) goes before what begins (kill, freeze), so
    # two faults that touch in time act in the order of time, not of the file.
    rank = {"thaw": 0, "restart": 0, "kill": 1, "freeze": 1}
    return {k: sorted(acts, key=lambda a: rank[a.action]) for k, acts in out.items()}
