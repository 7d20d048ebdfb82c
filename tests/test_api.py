"""The Python API's edges that docs/api.md states in words (its examples run elsewhere)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import short_scenario

import platoon
from platoon.protocol.errors import ScenarioError


def test_a_scenario_changed_in_memory_runs_in_process_not_distributed(tmp_path: Path) -> None:
    base = platoon.load_scenario(short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 1.0))
    changed = base.with_overrides(seed=base.sim.seed + 1)
    ran = platoon.run(changed, in_process=True, out=tmp_path / "changed")
    by_seed = platoon.run(base.source, in_process=True, seed=base.sim.seed + 1, out=tmp_path / "s")
    assert np.array_equal(ran.trajectory.state, by_seed.trajectory.state)
    assert ran.summary.seed == base.sim.seed + 1
    assert ran.log is None  # an in-process run records no bus
    with pytest.raises(ScenarioError, match="changed in memory"):
        platoon.run(changed, out=tmp_path / "dist")


def test_public_names_are_the_documented_ones() -> None:
    assert set(platoon.__all__) >= {"run", "load_scenario", "design", "open_log", "Summary"}
    assert platoon.__version__ != ""
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = platoon.nope  # type: ignore[attr-defined]
