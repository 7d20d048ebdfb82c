"""The bench's platoon: the example chain of N robots, and the ``platoon`` command line."""

from __future__ import annotations

from pathlib import Path

from platoon.tools.launch.children import platoon_exe

__all__ = ["chain_scenario", "platoon_argv"]

#: The example chain's parameters (scenarios/chain-10-lemniscate.toml).
_CHAIN_HEAD = """\
schema = 1
name = "bench-chain-{n}"
description = "platoon bench: a leader on a lemniscate and a chain of {f} followers"

[sim]
dt = 0.01
duration = {duration!r}
seed = 7

[sensors]
position = {{ dist = "uniform", low = 0.0, high = 2e-5 }}
velocity = {{ dist = "uniform", low = 0.0, high = 1e-3 }}

[[robot]]
id = "leader"
start = {{ x = 0.0, y = 0.0, theta = 0.7853981633974483, v = 0.0 }}
reference = {{ kind = "lemniscate", center = [0.0, 0.0], size = 4.0, omega = 0.1, phase = 0.0 }}
design = {{ method = "noise", alpha = 0.04, b = 1.55 }}
"""
_CHAIN_FOLLOWER = """
[[robot]]
id = "f{i}"
follows = "{prev}"
start = {{ x = {x!r}, y = {x!r}, theta = 0.7853981633974483, v = 0.0 }}
offset = {{ kind = "constant", value = [-0.4, -0.4] }}
sigma = 0.3
rho = 0.006
design = {{ method = "noise", alpha = 0.04, b = 1.55 }}
"""


def chain_scenario(path: Path, n: int, duration: float) -> Path:
    """Write a scenario of ``n`` robots: the example chain's leader and ``n - 1`` followers."""
    text = _CHAIN_HEAD.format(n=n, f=n - 1, duration=float(duration))
    for i in range(1, n):
        prev = "leader" if i == 1 else f"f{i - 1}"
        text += _CHAIN_FOLLOWER.format(i=i, prev=prev, x=round(-0.4 * i, 10))
    path.write_text(text)
    return path


def platoon_argv(*args: str) -> list[str]:
    """The argv of ``platoon ARGS...`` from this interpreter's environment."""
    return [platoon_exe(), *args]
