"""Helpers shared by the tests: scenario paths and a CLI runner."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from protocol.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"

#: Bound on any one CLI invocation made by a test.
CLI_TIMEOUT_S = 240


def scenario(name: str) -> Scenario:
    """Load ``scenarios/<name>.toml``."""
    return load_scenario(SCENARIOS / f"{name}.toml")


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``platoon ARGS`` as a real process, the way a user would, with a time bound."""
    exe = Path(sys.executable).with_name("platoon")
    return subprocess.run(
        [str(exe), *args],
        capture_output=True,
        text=True,
        timeout=CLI_TIMEOUT_S,
        cwd=cwd,
        check=False,
    )
