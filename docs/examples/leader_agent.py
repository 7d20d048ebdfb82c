"""A leader agent written from docs/protocol.md alone: the paper's law (9), no platoon import.

It runs law (9), ``u = K ẽ + a_r`` with the ``(a, ω)`` map of theory.md §2, for a leader
whose scenario entry pins its gain (``design = { method = "gain", K = … }``) and tracks a
``ramp`` or ``circle`` reference, with the same arithmetic as platoon's own law, operation
for operation. It declares the paper's law in its gains message (``law = "paper"``), so
the verdict computes every command it sends again; it publishes no Lyapunov matrix of its
own (the verdict finds one: law (9) does not use it). Start it in place of our agent::

    platoon run scenarios/paper-5.2-formation-case2-printed.toml --agent-command \\
        'leader=python docs/examples/leader_agent.py {robot} {run} {connect} {scenario}'

or by hand beside ``platoon world`` and ``platoon record``, as docs/protocol.md shows.
Limits: leaders with a pinned gain and a ramp or circle reference only; no scenario
overrides (seed, noise-free) and no secure mode; it reads the scenario file instead of
fetching it from the world.
"""

from __future__ import annotations

import math
import sys
import time
import tomllib

from minimal_agent import serve, to_unicycle


def reference_sample(ref: dict, t: float) -> tuple:
    """``(p_r, ṗ_r, p̈_r)`` of a ``ramp`` or ``circle`` reference (docs/scenarios.md)."""
    if ref["kind"] == "ramp":
        (x0, y0), (vx, vy) = ref["start"], ref["velocity"]
        x0, y0, vx, vy = float(x0), float(y0), float(vx), float(vy)
        return (x0 + vx * t, y0 + vy * t), (vx, vy), (0.0, 0.0)
    w = float(ref["omega"])
    th = w * t + float(ref.get("phase", 0.0))
    rc = float(ref["radius"]) * math.cos(th)
    rs = float(ref["radius"]) * math.sin(th)
    cx, cy = (float(c) for c in ref["center"])
    w2 = w * w
    return (cx + rc, cy + rs), (-w * rs, w * rc), (-w2 * rc, -w2 * rs)


def main(robot: str, run: str, connect: str, scenario_path: str) -> int:
    t0 = time.perf_counter()
    with open(scenario_path, "rb") as f:
        scenario = tomllib.load(f)
    (entry,) = [r for r in scenario["robot"] if r["id"] == robot]
    K = [[float(x) for x in row] for row in entry["design"]["K"]]
    v_min = float(entry.get("v_min", 0.01))
    dt = float(scenario["sim"]["dt"])

    def answer(m: dict) -> tuple:
        (px, py), (vx, vy), (ax, ay) = reference_sample(entry["reference"], m["k"] * dt)
        e = (m["pos"][0] - px, m["pos"][1] - py, m["vel"][0] - vx, m["vel"][1] - vy)
        f1, f2 = (k0 * e[0] + k1 * e[1] + k2 * e[2] + k3 * e[3] for k0, k1, k2, k3 in K)
        u1, u2 = f1 + ax, f2 + ay
        a, w = to_unicycle(u1, u2, m["theta"], m["v"], v_min)
        return a, w, (u1, u2), (f1, f2)

    gains = {
        "method": "gain",
        "K": K,
        "P": [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)],
        "certificate": {"message": "leader agent: the verdict certifies the scenario's claims"},
        "startup_s": time.perf_counter() - t0,
        "law": "paper",
    }
    return serve(robot, run, connect, gains, answer, "leader-agent")


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
