"""Planted bugs turn a shipped scenario's verdict to FAILED (docs/outputs.md, "Mutants").

Each mutant (:mod:`mutants`) is an edit of the real source, run in a fresh process on a
shipped scenario as shipped, with its noise (a bug of the agent process in a distributed
run, the rest in-process). The test checks the verdict and that docs/outputs.md's table
row says exactly what the run showed: which check caught the bug, when and at which tick.
The known misses are in the table too, each explained below it.
"""

from __future__ import annotations

import json
import re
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
        timeout=240,
        check=False,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    got: dict[str, object] = json.loads(res.stdout.splitlines()[-1])
    return got


def row(m: Mutant, got: dict[str, object]) -> str:
    """The table row of mutant ``m`` given its run's result."""
    first = got["first"]
    caught = "—" if first is None else f"`{first['check']}`"  # type: ignore[index]
    if first is None:
        at = "—"
    else:
        t = float(first["at"])  # type: ignore[index]
        at = f"{t:.2f} s (tick {round(t / float(got['dt']))})"  # type: ignore[arg-type]
    where = m.scenario + (f", {m.agent}'s agent process" if m.agent else "")
    also = [c for c in got["failed"] if first is None or c != first["check"]]  # type: ignore[union-attr,index]
    others = ", ".join(f"`{c}`" for c in also) or "—"
    return (
        f"| `{m.name}` | {m.kind} | {m.bug} | `{where}` | {got['verdict']} | {caught} | {at} "
        f"| {others} |"
    )


def test_the_table_has_the_bugs_the_issue_asks_for() -> None:
    kinds = {m.kind for m in MUTANTS}
    assert {"law", "agent", "world", "certificate"} <= kinds
    assert len(MUTANTS) >= 25
    assert sum(m.caught for m in MUTANTS) >= 23
    misses = [m.name for m in MUTANTS if not m.caught]
    text = DOC.read_text()
    for name in misses:  # every miss is explained under the table
        assert re.search(rf"^- `{re.escape(name)}`: ", text, re.M), name


@pytest.mark.parametrize("m", MUTANTS, ids=lambda m: m.name)
def test_mutant_is_caught_and_documented(m: Mutant) -> None:
    got = _run(m)
    if m.caught:
        assert got["verdict"] == "FAILED", got
    else:
        assert got["verdict"] != "FAILED", f"{m.name} is now caught: mark it so, {got}"
        assert got["verdict"] != "NOT VERIFIED" or m.kind == "verifier", got
    expected = row(m, got)
    rows = [ln for ln in DOC.read_text().splitlines() if ln.startswith(f"| `{m.name}` |")]
    assert rows == [expected], f"docs/outputs.md's row for {m.name} should read:\n{expected}"
