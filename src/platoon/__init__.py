"""platoon: a distributed simulator and LMI controller stack for platoons of mobile robots.

The Python API (``docs/api.md``)::

    import platoon
    result = platoon.run("scenarios/paper-5.2-formation-case2-printed.toml", in_process=True)
    result.summary.robots["f1"].final_position_error

The subpackages are :mod:`platoon.protocol` (the contract), :mod:`platoon.world` (the
plant and the world process), :mod:`platoon.agents` (LMI designs, control laws, the agent
process) and :mod:`platoon.tools` (the command line and everything that ties them together).

The API's names are loaded on first use (PEP 562): every process of a run imports this
package first, and the world, the recorder and the agents must not pay for the imports of
the whole API (cvxpy, the launcher, the log reader) at start-up (docs/performance.md).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from platoon.protocol.constants import DISTRIBUTION as _DISTRIBUTION

if TYPE_CHECKING:
    from platoon.protocol.scenario import Scenario, load_scenario
    from platoon.tools.api import (
        Check,
        LogSession,
        RobotSummary,
        RunResult,
        Summary,
        design,
        open_log,
        run,
    )

#: Each public name and the module that defines it.
_API: dict[str, str] = {
    "Check": "platoon.tools.api",
    "LogSession": "platoon.tools.api",
    "RobotSummary": "platoon.tools.api",
    "RunResult": "platoon.tools.api",
    "Scenario": "platoon.protocol.scenario",
    "Summary": "platoon.tools.api",
    "design": "platoon.tools.api",
    "load_scenario": "platoon.protocol.scenario",
    "open_log": "platoon.tools.api",
    "run": "platoon.tools.api",
}

__all__ = [
    "Check",
    "LogSession",
    "RobotSummary",
    "RunResult",
    "Scenario",
    "Summary",
    "__version__",
    "design",
    "load_scenario",
    "open_log",
    "run",
]


def __getattr__(name: str) -> Any:
    if name == "__version__":
        # importlib.metadata costs about 25 ms: not at every process's start-up.
        from importlib.metadata import PackageNotFoundError, version

        try:
            found = version(_DISTRIBUTION)
        except PackageNotFoundError:  # a source tree that was never installed
            found = "unknown"
        globals()["__version__"] = found
        return found
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module 'platoon' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
