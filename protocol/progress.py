"""The world's ``progress`` status line: written by the world, read by a launcher.

``platoon-world <run>: progress k=<tick>/<ticks> misses=<M> faults=<F>``, twice a wall
second while the world runs (docs/cli.md, "platoon world and platoon agent").
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

__all__ = ["WorldProgress"]

_LINE: Final = re.compile(r"progress k=(\d+)/(\d+) misses=(\d+) faults=(\d+)$")


@dataclass(frozen=True)
class WorldProgress:
    """Where a run stands.

    Attributes
    ----------
    k, ticks : int
        The tick the world is at, and the run's number of ticks.
    misses : int
        Deadline misses so far, over every robot.
    faults : int
        Messages a fault dropped, delayed, duplicated, reordered or corrupted so far.
    """

    k: int
    ticks: int
    misses: int
    faults: int

    @property
    def status(self) -> str:
        """The status word and its fields, as the world prints them."""
        return f"progress k={self.k}/{self.ticks} misses={self.misses} faults={self.faults}"

    @classmethod
    def parse(cls, line: str) -> WorldProgress | None:
        """The progress at the end of a status ``line``, or None if it is another line."""
        m = _LINE.search(line)
        return None if m is None else cls(*map(int, m.groups()))
