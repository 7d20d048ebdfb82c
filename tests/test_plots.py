"""Tests of :mod:`platoon.tools.report.plots` on a hand-built, analytic trajectory."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from platoon.protocol.trajectory import Trajectory
from platoon.tools.report import plots
from platoon.tools.report.plots import make_plots

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ALL_FILES = (
    "paths.png",
    "velocity_error.png",
    "position_error.png",
    "relative_position.png",
    "control_norm.png",
    "inputs.png",
)


def _fill_robot(traj: Trajectory, i: int, p: np.ndarray, target: np.ndarray, dt: float) -> None:
    """Fill robot ``i``'s columns from its position ``p`` and target path (T+1, 2)."""
    vel = np.gradient(p, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    tvel = np.gradient(target, dt, axis=0)
    tacc = np.gradient(tvel, dt, axis=0)
    theta = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    speed = np.hypot(vel[:, 0], vel[:, 1])
    traj.state[:, i] = np.column_stack([p, np.angle(np.exp(1j * theta)), speed])
    traj.error[:, i] = np.column_stack([p - target, vel - tvel])
    traj.target[:, i] = target
    a = np.gradient(speed, dt)[:-1]
    omega = np.gradient(theta, dt)[:-1]
    traj.cmd[:, i] = np.column_stack([np.clip(a, -0.05, 0.05), omega])
    traj.requested[:, i] = np.column_stack([a, omega])
    traj.u[:, i] = acc[:-1]
    traj.u_fb[:, i] = acc[:-1] - tacc[:-1]
    traj.accel[:, i] = acc[:-1]


def _circle_run(ticks: int = 500, dt: float = 0.1, followers: int = 1) -> Trajectory:
    """Leader converging to the §4.1 circle, followers converging to the §5.1 offset."""
    robots = ("leader", *(f"f{k + 1}" for k in range(followers)))
    follows = ("", *robots[:-1])
    traj = Trajectory.empty(robots, follows, ticks, dt)
    t = traj.t
    w = 0.25  # faster than the paper's 0.025 so 50 s show a good part of the circle
    ref = np.column_stack([2 * np.cos(w * t), 2 * np.sin(w * t)])
    decay = np.exp(-0.15 * t)[:, None]
    leader = ref + np.array([-0.1, 0.1]) * decay
    _fill_robot(traj, 0, leader, ref, dt)
    prev = leader
    for k in range(1, followers + 1):
        d = np.column_stack([1 - 2 * (1 - np.exp(-t)), -np.ones_like(t)])
        target = prev + d
        pos = target + np.array([0.3, 0.2 * k]) * decay
        _fill_robot(traj, k, pos, target, dt)
        traj.offset[:, k] = d
        prev = pos
    return traj


def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data.startswith(PNG_SIGNATURE), path
    assert len(data) > 5_000, (path, len(data))


def test_writes_every_figure(tmp_path: Path) -> None:
    traj = _circle_run()
    written = make_plots(
        traj,
        tmp_path / "plots",
        title="synthetic §5.1",
        eta={"leader": 0.04, "f1": 0.04},
        sigma={"f1": 0.02},
    )
    assert [p.name for p in written] == list(ALL_FILES)
    for path in written:
        assert path.parent == tmp_path / "plots"
        _assert_png(path)


def test_leader_only_skips_relative_position(tmp_path: Path) -> None:
    traj = _circle_run(followers=0)
    written = make_plots(traj, tmp_path, title="synthetic §4.1", eta={"leader": None})
    names = [p.name for p in written]
    assert "relative_position.png" not in names
    assert names == [n for n in ALL_FILES if n != "relative_position.png"]
    assert not (tmp_path / "relative_position.png").exists()
    for path in written:
        _assert_png(path)


def test_chain_of_three_and_nan_tolerance(tmp_path: Path) -> None:
    traj = _circle_run(ticks=200, followers=2)
    traj.u_fb[:, 2] = 0.0  # an exact zero must not break the log-scale decision
    traj.error[-1] = np.nan  # a run that stopped early leaves NaN rows
    written = make_plots(traj, tmp_path, title="chain", eta=None, sigma=None)
    assert [p.name for p in written] == list(ALL_FILES)
    for path in written:
        _assert_png(path)


def test_stride_index_keeps_ends_and_bound() -> None:
    assert np.array_equal(plots._stride_index(10), np.arange(10))
    idx = plots._stride_index(30_001)
    assert idx[0] == 0 and idx[-1] == 30_000
    assert idx.size <= plots.MAX_POINTS + 1
    assert np.all(np.diff(idx) > 0)


def test_long_run_lines_are_decimated() -> None:
    traj = _circle_run(ticks=30_000, dt=0.01, followers=1)
    fig = plots._control_norm(traj, "long", {"leader": 0.04}, {})
    data_lines = [ln for ax in fig.axes for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
    assert data_lines
    for line in data_lines:
        assert len(line.get_xdata()) <= plots.MAX_POINTS + 1
    # Every figure builder (no rendering) accepts the long run.
    for build in (plots._paths, plots._velocity_error, plots._position_error, plots._inputs):
        build(traj, "long")
    plots._relative_position(traj, "long")
