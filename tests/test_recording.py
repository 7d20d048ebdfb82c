"""Recording to MCAP with a real recorder process, and reading the files back."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest
from helpers import BusProbe, Child, platoon_argv, reserve_endpoint, run_cli, short_scenario

from platoon.protocol.trajectory import Trajectory
from platoon.tools.log.reader import open_log
from platoon.tools.log.regression import regress
from platoon.tools.log.session import load_run

RUN_TIMEOUT_S = 240


def _rel(key: str) -> str:
    return key.split("/", 2)[2]


@pytest.fixture(scope="module")
def case2_log(recorded_case2: Path) -> Path:
    """A real recorded distributed run of case 2 (``conftest.recorded_case2``)."""
    return recorded_case2


@pytest.mark.parametrize(
    ("name", "duration"),
    [
        # One robot, and three (the other cases record the same keys per robot).
        ("paper-4.1-single-printed", 3.0),
        ("paper-5.2-formation-case2-printed", 3.0),
    ],
)
def test_recorded_counts_equal_published_counts(tmp_path: Path, name: str, duration: float) -> None:
    path = short_scenario(tmp_path, name, duration)
    out = tmp_path / "out"
    res = run_cli("run", "--allow-not-verified", str(path), "--out", str(out), "-q", "--no-plots")
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    bus = summary["bus"]
    recorded = {_rel(k): v for k, v in bus["recorded"]["per_key"].items()}
    published = {_rel(k): v for k, v in bus["published"].items()}
    received = {_rel(k): v for k, v in bus["received"].items() if "/cmd/" in k}
    for key, count in {**published, **received}.items():
        assert recorded.get(key) == count, (key, recorded.get(key), count)
    robots = summary["robots"]
    for robot in robots:
        assert recorded[f"agent/{robot}/gains"] >= 1
    # Loss accounting: at this load nothing is lost, and the counts say so.
    assert bus["recorded"]["total_gaps"] == 0
    info = json.loads(run_cli("info", str(out / "session.mcap"), "--json").stdout)
    assert info["complete"] is True and info["total_gaps"] == 0
    assert info["messages"] == bus["recorded"]["messages"]


def test_info_plot_and_trajectory_from_the_log(case2_log: Path, tmp_path: Path) -> None:
    mcap = case2_log / "session.mcap"
    res = run_cli("info", str(mcap), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["scenario"] == "paper-formation-case2" and info["robots"] == ["leader", "f1", "f2"]
    assert info["duration_s"] == pytest.approx(5.0)
    kinds = {e["kind"] for e in info["events"]}
    assert {"start", "stop"} <= kinds
    assert any(not ev["alive"] for ev in info["liveliness"])
    text = run_cli("info", str(mcap))
    assert text.returncode == 0 and "channels" in text.stdout and "complete" in text.stdout
    res = run_cli("plot", str(mcap), "-o", str(tmp_path / "plots"))
    assert res.returncode == 0, res.stderr
    for png in (
        "paths",
        "velocity_error",
        "position_error",
        "relative_position",
        "control_norm",
        "inputs",
    ):
        assert (tmp_path / "plots" / f"{png}.png").stat().st_size > 5000
    from_log = load_run(open_log(mcap)).trajectory()
    written = Trajectory.load(case2_log / "trajectory.npz")
    for name in ("state", "cmd", "requested", "u", "u_fb", "error"):
        assert np.array_equal(getattr(from_log, name), getattr(written, name), equal_nan=True), name


def test_regression_replay_matches_and_catches_a_changed_gain(
    case2_log: Path, tmp_path: Path
) -> None:
    mcap = case2_log / "session.mcap"
    for in_process in (True, False):
        result = regress(mcap, "f1", in_process=in_process)
        assert result.identical and result.compared == 500, result
    log = open_log(mcap)
    changed = tmp_path / "changed.toml"
    changed.write_text(log.scenario_text.replace("-1.6724", "-1.6725"))
    from platoon.protocol.scenario import load_scenario

    scn = load_scenario(changed)
    for in_process in (True, False):
        result = regress(mcap, "f1", in_process=in_process, scenario=scn, scenario_file=changed)
        assert not result.identical
        assert result.mismatch is not None and result.mismatch.k == 0
        assert result.mismatch.got is not None and result.mismatch.expected != result.mismatch.got


def test_rerun_reproduces_the_log(case2_log: Path, tmp_path: Path) -> None:
    res = run_cli("rerun", str(case2_log / "session.mcap"), "--out", str(tmp_path / "again"))
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.startswith("identical:")


def test_sigkill_of_the_recorder_leaves_a_salvageable_file(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 8.0)
    endpoint = reserve_endpoint()
    out = tmp_path / "w"
    world = Child(
        platoon_argv(
            "world",
            str(path),
            "--listen",
            endpoint,
            "--run",
            "salv",
            "--out",
            str(out),
            "--clock",
            "realtime",
            "--expect-recorder",
        )
    )
    children = [world]
    try:
        world.wait_line(": ready", 60)
        mcap = tmp_path / "salv.mcap"
        recorder = Child(
            platoon_argv("record", "--run", "salv", "-o", str(mcap), "--connect", endpoint)
        )
        children.append(recorder)
        children += [
            Child(
                platoon_argv(
                    "agent", "--robot", r, "--connect", endpoint, "--run", "salv", str(path)
                )
            )
            for r in ("leader", "f1", "f2")
        ]
        with BusProbe(endpoint, "salv") as probe:
            probe.wait_tick(300)
            recorder.proc.send_signal(signal.SIGKILL)
            at_kill = probe.wait_tick(0).k  # the next state message after the kill
            probe.wait_event("recorder_lost")
        assert world.wait(RUN_TIMEOUT_S) == 0, world.err
    finally:
        for c in children:
            c.kill()
    log = open_log(mcap)
    assert not log.complete
    rec = load_run(log)
    last = max(s.k for s in rec.states["leader"])
    # At most the last second of data (100 ticks at 100 Hz) is lost.
    assert at_kill - last <= 100, (at_kill, last)
    info = json.loads(run_cli("info", str(mcap), "--json").stdout)
    assert info["complete"] is False and info["salvaged"]["last_tick"] == last
    text = run_cli("info", str(mcap)).stdout
    assert "SALVAGED" in text
    # Every message up to the salvage point is whole and in order.
    ks = [s.k for s in rec.states["f1"]]
    assert ks == list(range(len(ks)))
    # The verdict from a salvaged log: the missing ticks are outside every window.
    checked = run_cli("check", str(mcap), "-q", "--json")
    assert checked.returncode in (0, 1, 8), checked.stderr
    summary = json.loads(checked.stdout)
    assert summary["salvaged"] is True and summary["recorded_ticks"] <= last + 1
    for r in summary["robots"].values():
        assert r["hypotheses"]["failed_steps"]["recorded"] >= summary["ticks"] - last - 1


def test_info_on_a_bad_file_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    for cmd in ("info", "plot"):
        args = [cmd, str(bad)] + (["-o", str(tmp_path / "p")] if cmd == "plot" else [])
        res = run_cli(*args)
        assert res.returncode == 2, res.stderr
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "bad.mcap" in lines[0] and "Traceback" not in res.stderr
    res = run_cli("info", str(tmp_path / "missing.mcap"))
    assert res.returncode == 2 and "missing.mcap" in res.stderr


def test_replay_agent_cli_exit_status(case2_log: Path, tmp_path: Path) -> None:
    mcap = case2_log / "session.mcap"
    res = run_cli("replay", str(mcap), "--agent", "f2")
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.startswith("identical: 500 commands of f2")
    changed = tmp_path / "changed.toml"
    changed.write_text(open_log(mcap).scenario_text.replace("-0.7615", "-0.7616"))
    res = run_cli("replay", str(mcap), "--agent", "f2", "--in-process", "--scenario", str(changed))
    assert res.returncode == 1
    assert "MISMATCH at tick 0" in res.stdout and "expected" in res.stdout and "got" in res.stdout
    res = run_cli("replay", str(mcap), "--agent", "ghost", "--in-process")
    assert res.returncode == 2 and "ghost" in res.stderr and "Traceback" not in res.stderr
