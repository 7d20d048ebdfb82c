"""The world's progress status line: one format, written by the world, read by a launcher."""

from __future__ import annotations

import json
from pathlib import Path

from platoon.protocol.progress import WorldProgress


def test_a_progress_line_reads_back_as_written() -> None:
    p = WorldProgress(k=120, ticks=6000, misses=3, faults=17)
    assert WorldProgress.parse(f"platoon-world demo: {p.status}") == p
    assert WorldProgress.parse("platoon-world demo: running") is None
    assert WorldProgress.parse("platoon-world demo: progress k=1/2 misses=x faults=0") is None


def test_a_distributed_run_reports_its_progress(recorded_case2: Path) -> None:
    lines = (recorded_case2 / "logs" / "world.log").read_text().splitlines()
    seen = [p for p in map(WorldProgress.parse, lines) if p is not None]
    ks = [p.k for p in seen]
    assert seen and ks == sorted(ks)
    # The last line has the run's totals: every tick, its misses, and the messages the
    # scheduled fault (50 % loss on cmd/f2 for 1 s) dropped.
    world = json.loads((recorded_case2 / "world.json").read_text())
    last = seen[-1]
    assert (
        last.k == last.ticks == json.loads((recorded_case2 / "summary.json").read_text())["ticks"]
    )
    assert last.misses == sum(world["bus"]["deadline_misses"].values())
    dropped = sum(c.get("dropped", 0) for c in world["faults"].values())
    assert last.faults == dropped > 0
