"""Tests of :mod:`platoon.tools.report.plots` on a hand-built, analytic trajectory."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D

from platoon.protocol.trajectory import Trajectory
from platoon.tools.report import plots
from platoon.tools.report.plots import make_plots, robot_figure, svg_text
from platoon.tools.verdict.bounds import ERROR_RESOLUTION

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURES = (
    "paths",
    "velocity_error",
    "position_error",
    "relative_position",
    "control_norm",
    "inputs",
)
#: Every figure as PNG, then as SVG.
ALL_FILES = tuple(f"{name}.{ext}" for name in FIGURES for ext in ("png", "svg"))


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


def _assert_figure(path: Path) -> None:
    data = path.read_bytes()
    if path.suffix == ".png":
        assert data.startswith(PNG_SIGNATURE), path
        assert len(data) > 5_000, (path, len(data))
    else:
        root = ET.fromstring(data)  # well-formed XML whose root is an SVG element
        assert root.tag == "{http://www.w3.org/2000/svg}svg", path
        assert len(root.findall(".//{http://www.w3.org/2000/svg}path")) > 10, path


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
        _assert_figure(path)


def test_leader_only_skips_relative_position(tmp_path: Path) -> None:
    traj = _circle_run(followers=0)
    written = make_plots(traj, tmp_path, title="synthetic §4.1", eta={"leader": None})
    names = [p.name for p in written]
    assert "relative_position.png" not in names
    assert names == [n for n in ALL_FILES if not n.startswith("relative_position.")]
    assert not (tmp_path / "relative_position.png").exists()
    assert not (tmp_path / "relative_position.svg").exists()
    for path in written:
        _assert_figure(path)


def test_chain_of_three_and_nan_tolerance(tmp_path: Path) -> None:
    traj = _circle_run(ticks=200, followers=2)
    traj.u_fb[:, 2] = 0.0  # an exact zero must not break the log-scale decision
    traj.error[-1] = np.nan  # a run that stopped early leaves NaN rows
    written = make_plots(traj, tmp_path, title="chain", eta=None, sigma=None)
    assert [p.name for p in written] == list(ALL_FILES)
    for path in written:
        _assert_figure(path)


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


# --------------------------------------------------------------------------- the fixes


def _spiky_run() -> Trajectory:
    """The §5.2 symptom: f1 requests one ω spike far beyond the limit the plant applies."""
    traj = _circle_run(ticks=400, followers=1)
    traj.requested[200:204, 1, 1] = 68.0  # rad/s, against a 3 rad/s limit
    traj.cmd[200:204, 1, 1] = 3.0
    traj.requested[300, 1, 1] = -40.0
    traj.cmd[300, 1, 1] = -3.0
    traj.requested[:, 1, 0] = np.clip(traj.requested[:, 1, 0], -0.05, 0.05) * 30  # a near 1.5
    traj.cmd[:, 1, 0] = np.clip(traj.requested[:, 1, 0], -2.0, 2.0)
    return traj


def _horizontal_lines(ax: Axes) -> set[float]:
    return {
        float(ln.get_ydata()[0])
        for ln in ax.get_lines()
        if len(ln.get_ydata()) == 2 and ln.get_ydata()[0] == ln.get_ydata()[1]
    }


def test_inputs_draw_the_limits_and_a_spike_does_not_squash_the_applied_trace() -> None:
    traj = _spiky_run()
    fig = plots._inputs(traj, "spike", (2.0, 3.0))
    ax = fig.axes[3]  # f1's ω
    lo, hi = ax.get_ylim()
    applied = traj.cmd[:, 1, 1]
    # The applied trace and both limits are in view, at the scale of the limit ...
    assert lo < -3.0 and hi > 3.0 and hi - lo < 2 * 3.0 * 1.3
    assert lo <= np.nanmin(applied) and np.nanmax(applied) <= hi
    assert {3.0, -3.0} <= _horizontal_lines(ax)
    # ... not at the scale of the spike, which is marked at the edge instead.
    assert hi < 68.0
    edge = [
        ln
        for ln in ax.get_lines()
        if ln.get_marker() in ("^", "v") and ln.get_linestyle() == "None"
    ]
    assert {ln.get_marker() for ln in edge} == {"^", "v"}
    up = next(ln for ln in edge if ln.get_marker() == "^")
    assert np.allclose(up.get_ydata(), hi) and np.isclose(up.get_xdata()[0], traj.t[200], atol=0.4)
    assert any("68" in t.get_text() for t in ax.texts)  # the largest request, written
    legend = fig.legends[0]
    labels = [t.get_text() for t in legend.get_texts()]
    assert any("limit" in t and "3 rad/s" in t for t in labels)
    assert any("beyond the axis" in t for t in labels)
    # The leader's ω (0.25 rad/s on a circle) is far from its limit: not squashed to the
    # 3 rad/s lines, which the panel's title says are off scale.
    leader = fig.axes[1]
    assert leader.get_ylim()[1] < 1.0 and "off scale" in leader.get_title()
    assert not ({3.0, -3.0} & _horizontal_lines(leader))


def test_inputs_without_limits_scale_to_the_applied_commands() -> None:
    traj = _spiky_run()
    fig = plots._inputs(traj, "spike", None)
    hi = fig.axes[3].get_ylim()[1]
    assert hi < 68.0 and hi >= np.nanmax(traj.cmd[:, 1, 1])
    assert "limits not known" in fig.texts[0].get_text()


def test_log_error_axis_stops_at_the_meaningful_range() -> None:
    traj = _circle_run(ticks=500, followers=2)
    traj.error[0, 1:] = 0.0  # followers that start in their slot: ‖e‖ = 0 at t = 0
    fig = plots._position_error(traj, "log")
    ax = fig.axes[-1]
    assert ax.get_yscale() == "log"
    lo, hi = ax.get_ylim()
    norms = np.linalg.norm(traj.error, axis=-1)
    settled = np.median(norms[450:], axis=0)
    # Not down to the 1e-16 floor of the exact zeros; never below the verdict's
    # resolution; every robot's settled error and the largest error in view.
    assert lo >= ERROR_RESOLUTION
    assert lo <= settled.min() / 5
    assert lo >= settled.min() / 100
    assert hi >= norms.max()
    # A noise-free decay to zero is cut at the resolution of an error, not at 1e-16.
    traj.error[:] = traj.error[0] * np.exp(-0.8 * traj.t)[:, None, None]
    lo, _ = plots._position_error(traj, "decay").axes[-1].get_ylim()
    assert lo == ERROR_RESOLUTION


def test_target_paths_are_drawn_on_top_in_their_own_style() -> None:
    traj = _circle_run(ticks=300, followers=2)
    fig = plots._paths(traj, "targets")
    ax = fig.axes[0]
    lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
    robots = [ln for ln in lines if ln.get_label() in traj.robots or "(leader)" in ln.get_label()]
    targets = [ln for ln in lines if ln.get_linestyle() not in ("-", ":") and ln not in robots]
    assert len(robots) == len(targets) == 3
    assert min(t.get_zorder() for t in targets) > max(r.get_zorder() for r in robots)
    for t in targets:
        assert t.get_path_effects(), "a target has a casing that keeps it visible"
    assert all(r.get_linestyle() == "-" for r in robots)
    label = next(ln for ln in ax.get_lines() if ln.get_label() == "target path")
    assert isinstance(label, Line2D) and label.get_linestyle() == targets[0].get_linestyle()


def test_robot_figure_inlines_as_one_svg_element() -> None:
    traj = _spiky_run()
    fig = robot_figure(traj, "f1", eta=0.04, limits=(2.0, 3.0), max_points=200)
    assert len(fig.axes) == 3 and fig.axes[0].get_yscale() == "log"
    text = svg_text(fig)
    assert text.startswith("<svg") and text.rstrip().endswith("</svg>")
    assert "<?xml" not in text and "DOCTYPE" not in text
    ET.fromstring(text)
    # Decimated lines, but the spike's mark is found on every tick.
    data = [ln for ax in fig.axes for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
    assert max(len(ln.get_xdata()) for ln in data) <= 201
    assert any(ln.get_marker() == "^" for ln in fig.axes[2].get_lines())
