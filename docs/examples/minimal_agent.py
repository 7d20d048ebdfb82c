"""A follower agent written from docs/protocol.md alone: zenoh, msgpack and the stdlib.

It imports nothing of platoon. It runs the PD law of ``pd_controller.py`` (same
arithmetic, operation for operation, so a lockstep run is bit-identical) for one follower
of a scenario whose robot has ``[robot.params] kp, kv`` and a ``constant`` or
``exponential`` offset, and publishes its gain uncertified. Start it in place of our
agent::

    platoon run docs/examples/pd-case2.toml --agent-command \\
        'f1=python docs/examples/minimal_agent.py {robot} {run} {connect} {scenario}'

Limits: followers only; no scenario overrides (seed, noise-free) and no secure mode; it
reads the scenario file instead of fetching it from the world.
"""

from __future__ import annotations

import json
import math
import queue
import sys
import time
import tomllib

import msgpack
import zenoh

SCHEMA = 1  # docs/protocol.md, "The header"


def offset_sample(offset: dict, t: float) -> tuple:
    """``(d, ḋ, d̈)`` of a ``constant`` or ``exponential`` offset (docs/scenarios.md)."""
    if offset["kind"] == "constant":
        x, y = offset["value"]
        return (float(x), float(y)), (0.0, 0.0), (0.0, 0.0)
    lam = float(offset["rate"])
    g = math.exp(-lam * t)
    fx, fy = (float(v) for v in offset["from"])
    tx, ty = (float(v) for v in offset["to"])
    h = 1.0 - g
    ex = (fx - tx) * g
    ey = (fy - ty) * g
    lam2 = lam * lam
    d = (g * fx + h * tx, g * fy + h * ty)
    return d, (-lam * ex, -lam * ey), (lam2 * ex, lam2 * ey)


def to_unicycle(u1: float, u2: float, theta: float, v: float, v_min: float) -> tuple:
    """``(a, ω)`` from the Cartesian ``u`` (theory.md §2, with ``v_eff``)."""
    c = math.cos(theta)
    s = math.sin(theta)
    mag = max(abs(v), v_min)
    v_eff = mag if v >= 0.0 else -mag
    return c * u1 + s * u2, (-s * u1 + c * u2) / v_eff


def serve(robot: str, run: str, connect: str, gains: dict, answer, name: str) -> int:
    """Publish ``gains``, answer each measurement with ``answer(m) -> (a, ω, u, u_fb)``.

    The protocol's agent side (docs/protocol.md, "Writing an agent"), in one loop: every
    Zenoh callback only enqueues; the main loop answers each new measurement once, replies
    to gains queries, and stops on the world's ``stop`` event or when the world vanishes.
    Returns the exit status (7: the world vanished before its stop event).
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # The world has it off too (docs/protocol.md, "Topology"): with it on, this process
    # would only make a /dev/shm segment that it leaves behind when it is stopped.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    root = f"platoon/{run}"
    inbox: queue.SimpleQueue = queue.SimpleQueue()  # callbacks only enqueue
    payload = msgpack.packb(
        {"schema": SCHEMA, "type": "gains", "run": run, "seq": 0, "k": 0, "robot": robot, **gains}
    )
    with zenoh.open(conf) as session:
        cmd_pub = session.declare_publisher(
            f"{root}/cmd/{robot}",
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        gq = session.declare_queryable(
            f"{root}/agent/{robot}/gains", lambda q: inbox.put(("gq", q))
        )
        ms = session.declare_subscriber(f"{root}/meas/{robot}", lambda s: inbox.put(("meas", s)))
        es = session.declare_subscriber(f"{root}/events", lambda s: inbox.put(("event", s)))
        ws = session.liveliness().declare_subscriber(
            f"{root}/alive/world", lambda s: inbox.put(("world", s)), history=True
        )
        session.put(
            f"{root}/agent/{robot}/gains", payload, congestion_control=zenoh.CongestionControl.BLOCK
        )
        token = session.liveliness().declare_token(f"{root}/alive/agent/{robot}")
        seq, last_k, world_seen, status = 0, -1, False, 0
        while True:
            tag, item = inbox.get()
            if tag == "gq":
                item.reply(item.key_expr, payload)
            elif tag == "meas":
                m = msgpack.unpackb(item.payload.to_bytes())
                if m.get("schema") != SCHEMA or m.get("type") != "meas" or m.get("run") != run:
                    continue
                if m["robot"] != robot or m["k"] <= last_k:
                    continue  # not ours, a duplicate or overtaken
                last_k = m["k"]
                a, w, u, u_fb = answer(m)
                cmd = {
                    "schema": SCHEMA,
                    "type": "cmd",
                    "run": run,
                    "seq": seq,
                    "k": m["k"],
                    "robot": robot,
                    "a": a,
                    "omega": w,
                    "u": list(u),
                    "u_fb": list(u_fb),
                }
                cmd_pub.put(msgpack.packb(cmd))
                seq += 1
            elif tag == "event":
                e = msgpack.unpackb(item.payload.to_bytes())
                if e.get("type") == "event" and e.get("kind") == "stop":
                    break
            elif tag == "world":
                if item.kind == zenoh.SampleKind.PUT:
                    world_seen = True
                elif world_seen:
                    status = 7  # the world vanished before its stop event
                    break
        for entity in (token, ms, es, ws, gq):
            entity.undeclare()
    print(f"{name} {robot}: done: {seq} commands", flush=True)
    return status


def main(robot: str, run: str, connect: str, scenario_path: str) -> int:
    t0 = time.perf_counter()
    with open(scenario_path, "rb") as f:
        scenario = tomllib.load(f)
    (entry,) = [r for r in scenario["robot"] if r["id"] == robot]
    kp, kv = float(entry["params"]["kp"]), float(entry["params"]["kv"])
    v_min = float(entry.get("v_min", 0.01))
    dt = float(scenario["sim"]["dt"])

    def answer(m: dict) -> tuple:
        (px, py), (vx, vy), (ax, ay) = offset_sample(entry["offset"], m["k"] * dt)
        f1 = -kp * (m["pos"][0] - px) - kv * (m["vel"][0] - vx)
        f2 = -kp * (m["pos"][1] - py) - kv * (m["vel"][1] - vy)
        u1, u2 = f1 + ax, f2 + ay
        a, w = to_unicycle(u1, u2, m["theta"], m["v"], v_min)
        return a, w, (u1, u2), (f1, f2)

    gains = {
        "method": "pd-minimal",
        "K": [[-kp, 0.0, -kv, 0.0], [0.0, -kp, 0.0, -kv]],
        "P": [[0.0] * 4 for _ in range(4)],
        "certificate": {"certified": False, "message": "minimal agent: no certificate"},
        "startup_s": time.perf_counter() - t0,
    }
    return serve(robot, run, connect, gains, answer, "minimal-agent")


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
