"""A flood of malformed messages on the world's keys, during a real lockstep run.

The run must complete, the world must count (and record as events) exactly the messages
it rejected, and the robots must move exactly as in the clean in-process run: nothing
malformed reaches the integrator.
"""

from __future__ import annotations

import json
import queue
from pathlib import Path

import msgpack
from fuzz import (
    malformed,
    rejected_by,
    stale_cmds,
    valid_cmd,
    valid_event,
    valid_fault_ctl,
    valid_gains,
    valid_meas,
    wrong_type_on,
)
from helpers import BusProbe, Child, platoon_argv, reserve_endpoint, short_scenario

from platoon.protocol.bus import DATA_QOS
from platoon.protocol.scenario import load_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.protocol.wire import (
    ProtocolError,
    decode_cmd,
    decode_event,
    decode_fault_ctl,
    decode_gains,
    decode_meas,
)
from platoon.tools.inprocess import run_in_process

RUN = "fuzz"
FUTURE = 10**15


def _cmd_rejected(payload: bytes) -> bool:
    """The world rejects it: invalid, or a reply to a tick far in the future."""
    try:
        return decode_cmd(payload, run=RUN, robot="f2").k >= FUTURE
    except ProtocolError:
        return True


def test_malformed_messages_on_the_worlds_keys_are_counted_and_change_nothing(
    tmp_path: Path,
) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 60.0)
    endpoint = reserve_endpoint()
    out = tmp_path / "out"
    attack = {
        f"platoon/{RUN}/cmd/f2": stale_cmds(RUN, "f2", 100)
        + malformed(valid_cmd(RUN, "f2", 5), 1500, seed=1, keep=_cmd_rejected)
        + [(wrong_type_on(RUN, "f2"), "rejected")],
        f"platoon/{RUN}/agent/f2/gains": malformed(
            valid_gains(RUN, "f2"), 500, seed=2, keep=rejected_by(decode_gains, run=RUN, robot="f2")
        ),
        # Well-formed, but for a robot the scenario does not have.
        f"platoon/{RUN}/cmd/ghost": [
            (msgpack.packb(valid_cmd(RUN, "ghost", 7)), "rejected") for _ in range(100)
        ],
        f"platoon/{RUN}/agent/ghost/gains": [
            (msgpack.packb(valid_gains(RUN, "ghost")), "rejected") for _ in range(100)
        ],
    }
    expected = {
        key: sum(outcome == "rejected" for _, outcome in cases) for key, cases in attack.items()
    }
    # The agents' keys too: f1's measurements, and the events every agent reads. They
    # reject these themselves; the world never sees them.
    agent_side = {
        f"platoon/{RUN}/meas/f1": malformed(
            valid_meas(RUN, "f1"), 500, 3, keep=rejected_by(decode_meas, run=RUN, robot="f1")
        ),
        f"platoon/{RUN}/events": malformed(
            valid_event(RUN), 500, 4, keep=rejected_by(decode_event, run=RUN)
        ),
    }
    # Live-fault requests the world must refuse (a valid one would change the run).
    requests = malformed(
        valid_fault_ctl(RUN, "f1"), 200, seed=6, keep=rejected_by(decode_fault_ctl, run=RUN)
    )
    sent = sum(len(c) for c in attack.values()) + sum(len(c) for c in agent_side.values())
    sent += len(requests)
    run = Child(
        platoon_argv(
            "run",
            "--allow-failed-checks",
            str(path),
            "--out",
            str(out),
            "--run",
            RUN,
            "--listen",
            endpoint,
            "--no-plots",
            "-q",
        )
    )
    try:
        with BusProbe(endpoint, RUN) as probe:
            # After tick 1, a reply to tick 0 can only be stale.
            probe.wait_tick(2, timeout=180)
            everything = {**agent_side, **attack}  # the agents' first: the wait is on the world's
            pubs = {key: probe.session.declare_publisher(key, **DATA_QOS) for key in everything}
            for key, cases in everything.items():
                for payload, _ in cases:
                    pubs[key].put(payload)
            replies: queue.SimpleQueue[bytes] = queue.SimpleQueue()
            for payload, _ in requests:
                # The callback only queues: no Zenoh call inside it.
                probe.session.get(
                    f"platoon/{RUN}/control/fault",
                    lambda r: replies.put(r.ok.payload.to_bytes() if r.ok else b""),
                    payload=payload,
                )
            for _ in requests:
                reply = decode_event(replies.get(timeout=180), run=RUN)
                assert reply.kind == "error" and reply.detail, reply
            # Wait on the world's own events: one "rejected" per rejected message.
            total = sum(expected.values())
            seen = [0]

            def all_rejected(tag: str, msg: object) -> bool:
                if tag == "event" and getattr(msg, "kind", None) == "rejected":
                    seen[0] += 1
                return seen[0] >= total

            probe.wait(all_rejected, 180, f"{total} rejected events")
            for pub in pubs.values():
                pub.undeclare()
        assert run.wait(240) == 0, run.err[-5:]
    finally:
        run.kill()
    world = json.loads((out / "world.json").read_text())
    bus = world["bus"]
    assert bus["rejected"] == expected
    assert bus["stale_commands"] == {"f2": 100}
    # Besides the attack, the world received f2's own reply per tick and its gains (put
    # at start-up, and possibly also answered to the world's query).
    legit = {key: bus["received"][key] - len(cases) for key, cases in attack.items()}
    assert legit[f"platoon/{RUN}/cmd/f2"] == load_scenario(path).ticks
    assert legit[f"platoon/{RUN}/agent/f2/gains"] in (1, 2)
    assert legit[f"platoon/{RUN}/cmd/ghost"] == legit[f"platoon/{RUN}/agent/ghost/gains"] == 0
    kinds = [e["kind"] for e in world["events"]]
    assert kinds.count("live_fault_rejected") == len(requests)
    assert "live_fault" not in kinds
    rejected_events = [e for e in world["events"] if e["kind"] == "rejected"]
    assert len(rejected_events) == sum(expected.values())
    assert all(e["detail"].split(": ", 1)[1] for e in rejected_events)  # each names a reason
    # Nothing malformed reached the integrator: every robot moved as in the clean run.
    # (This is also the suite's full-length check that the README's main job, recorded,
    # is bit-identical to the in-process reference.)
    got = Trajectory.load(out / "trajectory.npz")
    assert got.equal(run_in_process(load_scenario(path)).trajectory, records=False)
    summary = json.loads((out / "summary.json").read_text())
    # The forged replies to tick 0 are replies on f2's key: on an open bus the verdict
    # cannot tell them from f2's agent answering again, and says so (docs/verdicts.md).
    assert summary["failed_checks"] == ["conformance:f2"], summary["failed_checks"]
    (conf,) = [c for c in summary["checks"] if c["name"] == "conformance" and c["robot"] == "f2"]
    assert "the measurement of tick 0 was answered 101 times" in conf["note"]
    assert set(summary["exit_codes"].values()) == {0}
    assert summary["bus"]["recorded"]["messages"] >= sent
    # Each agent rejected what was sent on its keys, and published one event for each,
    # which the recorder kept.
    ticks = load_scenario(path).ticks
    n_meas = len(agent_side[f"platoon/{RUN}/meas/f1"])
    n_events = len(agent_side[f"platoon/{RUN}/events"])
    for robot in ("leader", "f1", "f2"):
        want = n_events + (n_meas if robot == "f1" else 0)
        counts = summary["bus"]["agents"][robot]
        assert counts == {"commands": ticks, "rejected": want, "stale": 0}, robot
        per_key = summary["bus"]["recorded"]["per_key"]
        assert per_key[f"platoon/{RUN}/agent/{robot}/events"] == want, robot
    print(f"\nsent {sent} malformed or misaddressed messages; {sum(expected.values())} rejected")
