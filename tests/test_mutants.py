"""Planted bugs turn a shipped scenario's verdict to FAILED (docs/outputs.md, "Mutants").

Each mutant (:mod:`mutants`) is a one-place edit of the real source, run in a fresh
process on the cheapest shipped scenario that catches it. The test checks the verdict and
that docs/outputs.md's table row says exactly what the run showed: which check caught the
bug and when. The known blind spots are in the table too, with the verdict they get.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mutants import MUTANTS, Mutant

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "outputs.md"


def _run(m: Mutant) -> dict[str, object]:
    res = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("mutants.py")), m.name],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    got: dict[str, object] = json.loads(res.stdout.splitlines()[-1])
    return got


def row(m: Mutant, got: dict[str, object]) -> str:
    """The table row of mutant ``m`` given its run's result."""
    first = got["first"]
    caught = "—" if first is None else f"`{first['check']}`"  # type: ignore[index]
    at = "—" if first is None else f"{first['at']:.2f} s"  # type: ignore[index]
    scn = m.scenario + (" (noise-free)" if m.noise_free else "")
    return f"| `{m.name}` | {m.bug} | `{scn}` | {got['verdict']} | {caught} | {at} |"


@pytest.mark.parametrize("m", MUTANTS, ids=lambda m: m.name)
def test_mutant_is_caught_and_documented(m: Mutant) -> None:
    got = _run(m)
    if m.caught:
        assert got["verdict"] == "FAILED", got
    else:
        assert got["verdict"] != "FAILED", f"{m.name} is now caught: mark it so, {got}"
    expected = row(m, got)
    rows = [ln for ln in DOC.read_text().splitlines() if ln.startswith(f"| `{m.name}` |")]
    assert rows == [expected], f"docs/outputs.md's row for {m.name} should read:\n{expected}"
