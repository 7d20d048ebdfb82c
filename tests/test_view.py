"""The live view, watched by a real client of the Foxglove WebSocket protocol.

``platoon run --view --view-wait`` serves a realtime run that starts once the test's client
is watching; the test connects as the Foxglove app does
(:mod:`foxglove_client`), subscribes to the scene, every robot's error and the checks and
events, decodes each message with the schema the server advertised, and checks what it
received against the run's own ``trajectory.npz`` and ``summary.json``.
"""

from __future__ import annotations

import json
import math
import socket
from pathlib import Path

import foxglove
import numpy as np
import pytest
from foxglove_client import FoxgloveClient
from helpers import Child, platoon_argv, reserve_endpoint, run_cli, scenario, short_scenario

from platoon.protocol.keys import RunKeys
from platoon.protocol.messages import Command
from platoon.protocol.trajectory import Trajectory
from platoon.protocol.wire import CmdMsg, StateMsg
from platoon.tools.view.channels import ViewChannels
from platoon.tools.view.live import _View
from platoon.tools.view.scene import Platoon

SCENARIO = "paper-5.2-formation-case2-printed"
ROBOTS = ("leader", "f1", "f2")
DURATION_S = 4.0


def _heading(q: dict[str, float]) -> float:
    """The rotation about z of a quaternion (the app's orientation of an arrow)."""
    return 2.0 * math.atan2(q.get("z", 0.0), q.get("w", 0.0))


def _same_angle(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < 1e-12


def test_a_foxglove_client_sees_the_run_the_world_ran(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, SCENARIO, DURATION_S)
    out = tmp_path / "out"
    run = Child(
        platoon_argv(
            "run",
            str(path),
            "--clock",
            "realtime",
            "--view",
            "--view-port",
            "0",
            # Tick 0 waits for this client: it sees the whole run.
            "--view-wait",
            "-o",
            str(out),
            "--no-plots",
            "-q",
            "--allow-failed-checks",
        )
    )
    try:
        line = run.wait_line("platoon-run: view: ws://", 120)
        url = line.rsplit("view: ", 1)[1].strip()
        names = ["/platoon/scene", *(f"/platoon/{r}/error" for r in ROBOTS)]
        names += ["/platoon/checks", "/platoon/events"]
        got = []
        with FoxgloveClient(url) as client:
            # The view advertises every channel the docs name, with its schema.
            want = ViewChannels(foxglove.Context(), scenario(SCENARIO)).topics()
            named = {
                "/platoon/scene": "foxglove.SceneUpdate",
                "/platoon/checks": "platoon.Checks",
                "/platoon/events": "foxglove.Log",
                "/platoon/faults": "foxglove.Log",
            }
            for r in ROBOTS:
                named[f"/platoon/{r}/pose"] = "foxglove.PoseInFrame"
                named[f"/platoon/{r}/error"] = "platoon.Error"
                named[f"/platoon/{r}/command"] = "platoon.Command"
            assert want == named
            client.wait_channels(list(want), 30)
            assert {t: c["schemaName"] for t, c in client.channels.items()} == want
            client.subscribe(names)
            # The server closes when the run ends.
            got = list(client.messages(timeout=120))
        assert run.wait(120) == 0, run.err[-5:]
    finally:
        run.kill()

    traj = Trajectory.load(out / "trajectory.npz")
    summary = json.loads((out / "summary.json").read_text())
    dt_ns = round(summary["dt"] * 1e9)
    by_topic: dict[str, list] = {}
    for m in got:
        by_topic.setdefault(m.topic, []).append(m)

    # The scene: every robot's arrow sits at its state of the tick it names, heading along θ.
    scenes = by_topic.get("/platoon/scene", [])
    assert len(scenes) >= 10, f"{len(scenes)} scene updates"
    checked = 0
    for m in scenes:
        for e in m.data.get("entities", []):
            if not e["id"].startswith("robot/"):
                continue
            col = traj.column(e["id"].removeprefix("robot/"))
            k = int(next(kv["value"] for kv in e["metadata"] if kv["key"] == "k"))
            pose = e["arrows"][0]["pose"]
            x, y, th = traj.state[k, col, :3]
            assert (pose["position"].get("x", 0.0), pose["position"].get("y", 0.0)) == (x, y)
            assert _same_angle(_heading(pose["orientation"]), th)
            checked += 1
    assert checked >= 3 * 10

    # Each robot's error, tick by tick, is the run's true error; log time is sim time.
    ticks = traj.ticks
    for robot in ROBOTS:
        msgs = by_topic.get(f"/platoon/{robot}/error", [])
        ks = [m.data["k"] for m in msgs]
        assert ks == list(range(ticks + 1)), f"{robot}: {len(ks)} of {ticks + 1} ticks"
        col = traj.column(robot)
        for m in msgs:
            k = m.data["k"]
            assert np.allclose([m.data["ex"], m.data["ey"]], traj.error[k, col, :2], atol=1e-9)
            assert m.log_time - msgs[0].log_time == (k - ks[0]) * dt_ns

    # The world's start and stop events reached the events channel.
    events = " | ".join(m.data["message"] for m in by_topic.get("/platoon/events", []))
    assert "start" in events and "stop" in events, events

    # The last checks cover the whole run and reach the run's own verdict.
    checks = by_topic.get("/platoon/checks", [])
    assert checks, "no checks published"
    final = [c for c in checks if c.data.get("final")]
    assert final, "no final checks"
    # Before the end the verdict is never a pass: the run is not complete yet.
    assert all(c.data["verdict"] == "NOT VERIFIED" for c in checks if not c.data["complete"])
    assert final[-1].data["complete"], "the view missed part of the run"
    assert final[-1].data["verdict"] == summary["verdict"]
    statuses = {(c["name"], c["robot"]): c["status"] for c in final[-1].data["checks"]}
    assert statuses == {(c["name"], c["robot"]): c["status"] for c in summary["checks"]}


def test_a_taken_port_is_one_clear_line(tmp_path: Path, recorded_case2: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = run_cli(
            "view",
            "--run",
            "nobody",
            "--connect",
            "tcp/127.0.0.1:9",
            "--port",
            str(port),
            "--log",
            str(recorded_case2 / "session.mcap"),
        )
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0] and "Traceback" not in res.stderr


def _state(robot: str, k: int, x: float, y: float) -> StateMsg:
    return StateMsg(
        run="r", seq=k, k=k, robot=robot, x=x, y=y, theta=0.1, v=0.2, applied=None, requested=None
    )


def test_a_follower_target_needs_its_predecessor_of_the_same_tick() -> None:
    scn = scenario(SCENARIO)
    platoon = Platoon(scn)
    dt = scn.sim.dt
    # The follower's state of tick 3 comes before its predecessor's: no target yet.
    assert platoon.update(_state("f1", 3, 1.0, 2.0)) == []
    assert all(math.isnan(v) for v in platoon.robots["f1"].target)
    known = platoon.update(_state("leader", 3, 5.0, 6.0))
    assert {r.id for r in known} == {"leader", "f1"}
    from platoon.agents.offsets import make_offset
    from platoon.agents.references import make_reference

    d = make_offset(scn.robot("f1").offset).sample(3 * dt)[0]
    assert platoon.robots["f1"].target == (5.0 + d[0], 6.0 + d[1])
    p = make_reference(scn.robot("leader").reference).sample(3 * dt)[0]
    assert platoon.robots["leader"].error == (5.0 - p[0], 6.0 - p[1])
    # A predecessor of another tick does not place the follower.
    assert platoon.update(_state("f1", 4, 1.0, 2.0)) == []


@pytest.mark.parametrize("bad", [["--port", "70000"], ["--run", "no/slash"]])
def test_bad_view_options_are_one_line(bad: list[str]) -> None:
    args = ["view", "--run", "r", *bad] if bad[0] != "--run" else ["view", *bad]
    res = run_cli(*args)
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert res.stderr.strip(), res


def test_a_replay_waits_for_its_watcher_and_shows_every_tick(recorded_case2: Path) -> None:
    from platoon.tools.log.reader import open_log
    from platoon.tools.log.session import load_run

    session = recorded_case2 / "session.mcap"
    end_s = 2.0
    replay = Child(
        platoon_argv(
            "replay",
            str(session),
            "--view",
            "--view-port",
            "0",
            "--listen",
            reserve_endpoint(),
            "--end",
            str(end_s),
        )
    )
    try:
        url = replay.wait_line(": view: ws://", 60).rsplit("view: ", 1)[1].strip()
        with FoxgloveClient(url) as client:
            names = [f"/platoon/{r}/error" for r in ROBOTS]
            client.wait_channels(names, 30)
            client.subscribe(names)
            got = list(client.messages(timeout=60))
        assert replay.wait(60) == 0, replay.err[-5:]
    finally:
        replay.kill()
    rec = load_run(open_log(session))
    traj = rec.trajectory()
    last = round(end_s / rec.scenario.sim.dt)
    for robot in ROBOTS:
        msgs = [m for m in got if m.topic == f"/platoon/{robot}/error"]
        # The replay started only once this client had subscribed: nothing is missing.
        assert [m.data["k"] for m in msgs] == list(range(last + 1)), robot
        col = traj.column(robot)
        for m in msgs:
            assert np.allclose([m.data["ex"], m.data["ey"]], traj.error[m.data["k"], col, :2])


def _cmd(robot: str, seq: int, k: int) -> CmdMsg:
    return CmdMsg(
        run="r",
        seq=seq,
        cmd=Command(k=k, robot=robot, a=0.0, omega=0.0, u=(0.0, 0.0), u_fb=(0.0, 0.0)),
    )


def test_a_run_is_complete_with_each_agents_first_command_whatever_tick_it_answers() -> None:
    # In realtime an agent that finds tick 1's measurement already queued answers only
    # that one: its first command (seq 0) answers k = 1, and there is none for tick 0.
    scn = scenario(SCENARIO)
    robots = [r.id for r in scn.robots]
    view = _View(RunKeys("r"), scn, foxglove.Context())
    for k in range(scn.ticks + 1):
        for r in robots:
            view.msgs.add(_state(r, k, 0.0, 0.0), r)
    view.world_gone = True
    for r in robots:
        view.msgs.add(_cmd(r, 1, 2), r)
    assert not view.complete(), "without any agent's first command, the view came late"
    for r in robots:
        view.msgs.add(_cmd(r, 0, 1), r)
    assert view.complete()
    view.world_gone = False
    assert not view.complete(), "a run the world has not ended is not complete"
