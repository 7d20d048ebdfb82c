"""LMI solve times for ``platoon bench``, measured in a fresh process.

``python -m platoon.tools.bench.lmi METHOD REPS`` prints one JSON object: the import time of the
design module (cvxpy, Clarabel), the first solve in the process (*cold*: cvxpy's first
canonicalisation and the solver's first call included) and ``REPS`` further solves of the
same problem (*warm*).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from typing import Any

__all__ = ["METHODS"]

#: The problems timed: the paper's parameters (README examples and scenario case 2).
METHODS: dict[str, dict[str, Any]] = {
    "decay": {"alpha": 0.04},
    "input-bound": {"alpha": 0.04, "eta": 0.04, "mu1": 4.0, "mu2": 0.3},
    "noise": {"alpha": 0.04, "b": 1.55},
    "verify-gain": {
        "K": [[-1.6724, 0.0, -0.7615, 0.0], [0.0, -1.6724, 0.0, -0.7615]],
        "alpha": 0.04,
        "b": 1.6,
    },
}


def _solver(method: str) -> Callable[[], object]:
    from platoon.agents import lmi

    params = METHODS[method]
    if method == "decay":
        return lambda: lmi.design_decay(**params)
    if method == "input-bound":
        return lambda: lmi.design_input_bound(**params)
    if method == "noise":
        return lambda: lmi.design_noise(**params)
    return lambda: lmi.verify_gain(**params)


def main() -> None:
    method, reps = sys.argv[1], int(sys.argv[2])
    t0 = time.perf_counter()
    solve = _solver(method)
    imported = time.perf_counter() - t0
    times = []
    for _ in range(reps + 1):
        t = time.perf_counter()
        solve()
        times.append(time.perf_counter() - t)
    print(json.dumps({"import_s": imported, "cold_s": times[0], "warm_s": times[1:]}))


if __name__ == "__main__":
    main()
