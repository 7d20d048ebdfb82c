"""Write an N-robot chain scenario: the leader on a lemniscate, each follower 0.57 m behind.

The chains of docs/string-stability.md and ``scenarios/chain-32-*.toml`` come from here::

    python docs/examples/chain.py 32 paper > scenarios/chain-32-paper.toml
    python docs/examples/chain.py 32 string-stable > scenarios/chain-32-string-stable.toml
    python docs/examples/chain.py 4 string-stable --duration 30 \
        > scenarios/chain-4-string-stable.toml

``paper`` is the paper's law (22) with sigma = 0.05, rho = 0.001 (sigma/rho = 50, as in the
paper's cases); ``string-stable`` is ``platoon.agents.builtin:StringStable``, law (22) with
the predecessor's command fed forward, whose Assumption 2 bounds only the unannounced part
of the predecessor's acceleration, so that sigma = 0.01 suffices, with a wide layer
rho = 0.1 that passes little noise (theory-notes §14).
"""

from __future__ import annotations

import argparse
import math

#: The offset from the predecessor, m: 0.57 m behind it along the reference's start heading.
OFFSET = (-0.4, -0.4)
#: The chains' requirements: each robot within this of its slot (m) from this time (s) on,
#: and no two robots closer than this (m).
TRACKING_M = 0.005
TRACKING_AFTER_S = 10.0
MIN_DISTANCE_M = 0.3
LAWS = {
    "paper": {"sigma": 0.05, "rho": 0.001, "controller": None},
    "string-stable": {
        "sigma": 0.01,
        "rho": 0.1,
        "controller": "platoon.agents.builtin:StringStable",
    },
}


def chain_toml(n: int, law: str, duration: float = 120.0, seed: int = 7) -> str:
    """The scenario text of an ``n``-robot chain (a leader and ``n − 1`` followers)."""
    spec = LAWS[law]
    heading = math.pi / 4
    lines = [
        f"# A {n}-robot chain on a figure eight, {law} law: written by docs/examples/chain.py.",
        "# The leader tracks a lemniscate of Gerono (half-width 4 m, 0.1 rad/s) from (0, 0);",
        "# each follower f_i follows f_{i-1} at the constant offset [-0.4, -0.4] and starts",
        "# exactly on it, at rest. Noise as in the paper. See docs/string-stability.md.",
        "schema = 1",
        f'name = "chain-{n}-{law}"',
        f'description = "Leader on a lemniscate and a chain of {n - 1} followers ({law} law)"',
        "",
        "[sim]",
        "dt = 0.01",
        f"duration = {duration}",
        f"seed = {seed}",
        "",
        "[sensors]",
        'position = { dist = "uniform", low = 0.0, high = 2e-5 }',
        'velocity = { dist = "uniform", low = 0.0, high = 1e-3 }',
        "",
        "[[robot]]",
        'id = "leader"',
        f"start = {{ x = 0.0, y = 0.0, theta = {heading!r}, v = 0.0 }}",
        'reference = { kind = "lemniscate", center = [0.0, 0.0], size = 4.0, omega = 0.1, '
        "phase = 0.0 }",
        'design = { method = "noise", alpha = 0.04, b = 1.55 }',
    ]
    for i in range(1, n):
        pred = "leader" if i == 1 else f"f{i - 1}"
        x, y = OFFSET[0] * i, OFFSET[1] * i
        lines += [
            "",
            "[[robot]]",
            f'id = "f{i}"',
            f'follows = "{pred}"',
            f"start = {{ x = {x!r}, y = {y!r}, theta = {heading!r}, v = 0.0 }}",
            f'offset = {{ kind = "constant", value = [{OFFSET[0]!r}, {OFFSET[1]!r}] }}',
            f"sigma = {spec['sigma']!r}",
            f"rho = {spec['rho']!r}",
            'design = { method = "noise", alpha = 0.04, b = 1.55 }',
        ]
        if spec["controller"]:
            lines.append(f'controller = "{spec["controller"]}"')
    lines += [
        "",
        "# Requirements: every robot's position error (a follower's, from its predecessor) at",
        f"# most {TRACKING_M} m from t = {TRACKING_AFTER_S} s on (the string-stable chain of 32",
        f"# reaches 3 mm there); no two robots closer than {MIN_DISTANCE_M} m (they start",
        f"# {math.hypot(*OFFSET):.2f} m apart).",
        "[[requirement]]",
        'name = "tracking"',
        'kind = "position_error"',
        f"max = {TRACKING_M!r}",
        f"after = {TRACKING_AFTER_S!r}",
        "",
        "[[requirement]]",
        'name = "no-collision"',
        'kind = "min_distance"',
        f"min = {MIN_DISTANCE_M!r}",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    """Print the scenario."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("n", type=int, help="robots in the chain, leader included (>= 2)")
    parser.add_argument("law", choices=sorted(LAWS))
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    if args.n < 2:
        parser.error("n must be at least 2")
    print(chain_toml(args.n, args.law, args.duration, args.seed), end="")


if __name__ == "__main__":
    main()
