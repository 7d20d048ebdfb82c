"""Figures of a run: the analogues of the paper's Figs. 4–15, as PNG and SVG.

:func:`make_plots` draws, from a :class:`platoon.protocol.trajectory.Trajectory`, each
figure below twice, ``NAME.png`` and ``NAME.svg``:

=========================  =============================================  ==============
file                       content                                        paper
=========================  =============================================  ==============
``paths.png``              x–y paths, targets dashed on top, formations   Figs. 5, 7, 11, 15
``velocity_error.png``     ``e_v`` (x, y) vs time, one subplot per robot  Figs. 4, 10, 14
``position_error.png``     ``e_p`` (x, y) per robot, and ``‖e‖`` (log)    —
``relative_position.png``  follower − predecessor against ``d(t)``        Figs. 8, 9, 13
``control_norm.png``       ``‖u‖`` and ``‖K e‖`` per robot, with ``η``    Figs. 6, 12
``inputs.png``             applied and requested ``(a, ω)``, with limits  —
``link.png``               command age, held and braked ticks per robot   —
=========================  =============================================  ==============

``relative_position.png`` is skipped when the run has no follower, ``link.png`` when
every command was the agent's own, on time (no fault or loss acted). The figures use the
object-oriented :class:`matplotlib.figure.Figure` API only: no pyplot, no global state,
no backend switch (``savefig`` picks Agg for PNG and its SVG backend for SVG). Long runs
are decimated by a stride to at most :data:`MAX_POINTS` points per line.

:func:`robot_figure` draws one robot's error norms and inputs (the HTML report's per-robot
figure), :func:`paths_figure` the paths alone, and :func:`svg_text` renders a figure as an
SVG element to inline in a page.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from platoon.protocol.constants import STEADY_STATE_FRACTION
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, Trajectory

__all__ = ["MAX_POINTS", "make_plots", "paths_figure", "robot_figure", "svg_text"]

#: Most points drawn per line; longer series are decimated by a stride.
MAX_POINTS = 5000

#: Floor of the log-scale error norm (an exact zero has no logarithm); the axis itself
#: stops well above it (:func:`_log_limits`).
_NORM_FLOOR = 1e-16

#: A log y-axis is used when the positive data span more than this many decades.
_LOG_DECADES = 3.0

#: Formations of up to this many robots are drawn as closed polygons (the paper's
#: triangle); longer chains as the open line leader → f1 → f2 → ….
_MAX_CLOSED_POLYGON = 4

#: Above this many robots the legend of ``paths.png`` goes outside the axes.
_INLINE_LEGEND_ROBOTS = 4

#: A log axis of norms starts this factor below the smallest robot's settled level.
_BELOW_SETTLED = 10.0

#: The inputs' panels: symbol and axis label, and the unit of each.
_INPUTS = (("a", "a [m/s²]"), ("ω", "ω [rad/s]"))
_INPUT_UNITS = ("m/s²", "rad/s")

#: An input's limit is drawn when the commands come within this factor of it; farther
#: away its line would squash them to a sliver, and the legend names it off scale instead.
_LIMIT_REACH = 3.0

#: Headroom of an input's axis above and below what it shows, as a fraction of the span.
_INPUT_PAD = 0.08

#: Most off-axis requests marked per panel: the largest, one per run of ticks.
_MAX_MARKS = 100

#: The style of the limit lines: colour, width, dash pattern.
_LIMIT_COLOR = "0.2"
_LIMIT_LW = 1.0
_LIMIT_DASH = (0, (5, 3))

_DPI = 110
_COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")


def make_plots(
    traj: Trajectory,
    out_dir: Path,
    *,
    title: str,
    eta: dict[str, float | None] | None = None,
    sigma: dict[str, float] | None = None,
    limits: tuple[float, float] | None = None,
) -> list[Path]:
    """Write the figures of a run into ``out_dir``, each as PNG and as SVG.

    Parameters
    ----------
    traj : Trajectory
        The run's arrays (robots in scenario order; the leader has ``follows == ""``).
    out_dir : Path
        Directory for the files; created if missing.
    title : str
        Included in every figure's title (e.g. the scenario name).
    eta : dict of str to float or None, optional
        Per-robot bound ``η`` on ``‖K e‖`` (Theorem 2 / 5); a horizontal line is drawn
        in ``control_norm.png`` for every robot whose value is not ``None``.
    sigma : dict of str to float, optional
        Per-follower bound ``σ`` on the predecessor's acceleration (Assumption 2); with
        ``eta`` it adds a line at ``η + σ``, which bounds a follower's ``‖u‖``.
    limits : tuple of float, optional
        ``(|a| max, |ω| max)``, the actuator limits the plant enforced on every robot
        (the scenario's ``[limits]``), drawn as dashed lines in ``inputs.png``; without
        them the inputs' axes are scaled to the applied commands alone.

    Returns
    -------
    list of Path
        The files written: for each figure, in the order of the table in the module
        docstring, its ``.png`` then its ``.svg``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    eta = eta or {}
    sigma = sigma or {}

    figures: list[tuple[str, Figure]] = [
        ("paths", _paths(traj, title)),
        ("velocity_error", _velocity_error(traj, title)),
        ("position_error", _position_error(traj, title)),
    ]
    if _followers(traj):
        figures.append(("relative_position", _relative_position(traj, title)))
    figures.append(("control_norm", _control_norm(traj, title, eta, sigma)))
    figures.append(("inputs", _inputs(traj, title, limits)))
    if traj.fallback.any() or traj.age.any() or traj.tainted.any():
        figures.append(("link", _link(traj, title)))

    written: list[Path] = []
    for name, fig in figures:
        png = out_dir / f"{name}.png"
        svg = out_dir / f"{name}.svg"
        fig.savefig(png, dpi=_DPI)
        # Without the date matplotlib writes, two draws of a run differ only in element ids.
        fig.savefig(svg, metadata={"Date": None})
        written += [png, svg]
    return written


def robot_figure(
    traj: Trajectory,
    robot: str,
    *,
    eta: float | None = None,
    limits: tuple[float, float] | None = None,
    max_points: int = MAX_POINTS,
) -> Figure:
    """One robot's error norms (log) and applied and requested ``(a, ω)`` with limits.

    The HTML report's per-robot figure: the panels of ``position_error.png``'s last row,
    ``control_norm.png`` and ``inputs.png`` for that robot alone.

    Parameters
    ----------
    traj : Trajectory
        The run's arrays.
    robot : str
        The robot's id (a column of ``traj``).
    eta : float, optional
        The robot's bound ``η`` on ``‖K e‖``, drawn dashed when given.
    limits : tuple of float, optional
        ``(|a| max, |ω| max)``, as for :func:`make_plots`.
    max_points : int
        Most points per line (a page holding a figure per robot stays light).
    """
    i = traj.column(robot)
    fig, axes = _grid_figure(3, 1, width=8.0, row_height=1.9, legend_in=_INPUT_LEGEND_IN + 0.2)
    idx = _stride_index(traj.t.shape[0], max_points)
    t = traj.t[idx]
    full = _norm(traj.error[:, i])
    pos = _norm(traj.error[:, i, 0:2])
    ax = axes[0, 0]
    ax.semilogy(t, np.maximum(full[idx], _NORM_FLOOR), color="C0", lw=1.2, label="‖e‖")
    ax.semilogy(t, np.maximum(pos[idx], _NORM_FLOOR), color="C1", lw=1.0, label="‖$e_p$‖")
    n_u = traj.u_fb.shape[0]
    fb = _norm(traj.u_fb[:, i])
    iu = _stride_index(n_u, max_points)
    ax.semilogy(
        traj.t[:n_u][iu], np.maximum(fb[iu], _NORM_FLOOR), color="C2", lw=0.9, label="‖K ẽ‖"
    )
    series = [full, pos, fb]
    if eta is not None:
        ax.axhline(eta, color="C3", lw=1.0, ls="--", label=f"η = {eta:.3g}")
        series.append(np.array([eta]))
    _clip_log_axis(ax, series)
    _finish(ax, xlabel=None, ylabel="norm", title=f"{_label(traj, i)}: error and feedback")
    iu_cmd = _stride_index(traj.cmd.shape[0], max_points)
    style = "steps-post" if iu_cmd.size == traj.cmd.shape[0] else "default"
    marked = False
    for j, (sym, ylabel) in enumerate(_INPUTS):
        ax = axes[1 + j, 0]
        limit = None if limits is None else limits[j]
        panel = _input_panel(
            ax, traj, i, j, iu_cmd, limit, color=_color(i), style=style, unit=_INPUT_UNITS[j]
        )
        marked |= panel.marked
        _finish(
            ax,
            xlabel="t [s]" if j == 1 else None,
            ylabel=ylabel,
            title=f"{sym}{panel.title_note(_INPUT_UNITS[j])}",
            legend=False,
        )
    _input_legend(fig, limits, marked)
    return fig


def svg_text(fig: Figure) -> str:
    """``fig`` rendered as one ``<svg>`` element, without the XML prologue, to inline in HTML."""
    buf = io.BytesIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue().decode("utf-8")
    return text[text.index("<svg") :]


# --------------------------------------------------------------------------- helpers


def _stride_index(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices ``0, s, 2s, …`` (plus the last one) keeping at most ~``max_points``."""
    if n <= max_points:
        return np.arange(n)
    stride = math.ceil(n / max_points)
    idx = np.arange(0, n, stride)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return idx


def _color(i: int) -> str:
    return _COLORS[i % len(_COLORS)]


#: The dash pattern of target paths: short dashes, distinct from the solid robot paths
#: and the dotted formations.
_TARGET_DASH = (0, (3.5, 2.0))


def _dark(color: str) -> tuple[float, float, float]:
    """``color`` darkened, so a target stands out on top of its robot's lighter path."""
    r, g, b = to_rgb(color)
    return (0.55 * r, 0.55 * g, 0.55 * b)


def _label(traj: Trajectory, i: int) -> str:
    robot = traj.robots[i]
    if traj.follows[i] == "" and "leader" not in robot.lower():
        return f"{robot} (leader)"
    return robot


def _suptitle(fig: Figure, text: str) -> None:
    """Figure title a fixed distance below the top edge, clear of the axes' titles."""
    height = fig.get_figheight()
    fig.suptitle(text, y=1.0 - 0.12 / height, va="top")


def _followers(traj: Trajectory) -> list[tuple[int, int]]:
    """``(follower column, predecessor column)`` pairs, in scenario order."""
    pairs = []
    for i, pred in enumerate(traj.follows):
        if pred and pred in traj.robots:
            pairs.append((i, traj.column(pred)))
    return pairs


def _chain_order(traj: Trajectory) -> list[int] | None:
    """Columns from the leader down a simple chain, or ``None`` if it is not one."""
    leaders = [i for i, f in enumerate(traj.follows) if f == ""]
    if len(leaders) != 1:
        return None
    successor: dict[str, int] = {}
    for i, pred in enumerate(traj.follows):
        if pred:
            if pred in successor:
                return None
            successor[pred] = i
    order = [leaders[0]]
    while traj.robots[order[-1]] in successor and len(order) <= len(traj.robots):
        order.append(successor[traj.robots[order[-1]]])
    return order if len(order) == len(traj.robots) else None


#: Fixed margins of the grid figures, in inches. A layout engine ("constrained") would
#: cost about a second per figure of 20 axes, most of the time budget of a long run.
_TOP_IN = 0.75
_BOTTOM_IN = 0.55
_LEFT_IN = 0.95
_RIGHT_IN = 0.25
_HGAP_IN = 0.45
_WGAP_IN = 0.95


def _grid_figure(
    nrows: int, ncols: int, *, width: float, row_height: float, legend_in: float = 0.0
) -> tuple[Figure, np.ndarray]:
    """A figure of ``nrows × ncols`` axes (shared x) with fixed margins in inches.

    ``legend_in`` inches are left free at the bottom for a figure legend.
    """
    bottom_in = _BOTTOM_IN + legend_in
    height = _TOP_IN + bottom_in + row_height * nrows
    axes_h = (height - _TOP_IN - bottom_in - (nrows - 1) * _HGAP_IN) / nrows
    axes_w = (width - _LEFT_IN - _RIGHT_IN - (ncols - 1) * _WGAP_IN) / ncols
    fig = Figure(figsize=(width, height))
    axes = fig.subplots(
        nrows,
        ncols,
        squeeze=False,
        sharex=True,
        gridspec_kw={
            "left": _LEFT_IN / width,
            "right": 1.0 - _RIGHT_IN / width,
            "top": 1.0 - _TOP_IN / height,
            "bottom": bottom_in / height,
            "hspace": _HGAP_IN / axes_h,
            "wspace": _WGAP_IN / axes_w,
        },
    )
    return fig, np.asarray(axes)


def _finish(
    ax: Axes, *, xlabel: str | None, ylabel: str, title: str | None = None, legend: bool = True
) -> None:
    """Axis labels, subplot title, grid and (if ``legend``) the legend of ``ax``.

    Figures whose rows repeat the same line styles put the legend in the first row only:
    a legend costs about 10 ms per axes, a budget that matters with 20 axes.
    """
    if xlabel is not None:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title, fontsize="medium")
    ax.grid(True, alpha=0.4)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")


def _log_limits(series: Sequence[np.ndarray]) -> tuple[float, float] | None:
    """``(bottom, top)`` of a log axis over the meaningful range of some norms.

    The top is the largest value. The bottom is a decade (:data:`_BELOW_SETTLED`) below
    the smallest *settled level*: per series, the median of its positive values over the
    steady-state window (the last ``STEADY_STATE_FRACTION`` of it, as the summary's
    steady-state metrics). Why: a settled error sits at its noise floor, and what lies a
    decade below the lowest floor is noise scatter or an exact zero (a follower that starts
    in its slot has ``‖e‖ = 0`` at ``t = 0``, floored to 1e-16), which would otherwise
    stretch the axis over 15 decades and squash the run into its top quarter. It never
    goes below ``ERROR_RESOLUTION`` (1e-12), the resolution of an error the verdict
    assumes: a noise-free run decays towards that and no further meaningfully. ``None``
    when no value is positive.
    """
    # Imported here: the verdict's bounds load the LMI stack, which only this needs.
    from platoon.tools.verdict.bounds import ERROR_RESOLUTION

    tops: list[float] = []
    levels: list[float] = []
    for s in series:
        v = np.ravel(np.asarray(s, dtype=float))
        v = v[np.isfinite(v)]
        positive = v[v > 0]
        if not positive.size:
            continue
        tops.append(float(positive.max()))
        tail = v[math.floor((1.0 - STEADY_STATE_FRACTION) * v.size) :]
        tail = tail[tail > 0]
        if tail.size:
            levels.append(float(np.median(tail)))
    if not tops:
        return None
    top = max(tops)
    bottom = min(levels) / _BELOW_SETTLED if levels else ERROR_RESOLUTION
    bottom = min(max(bottom, ERROR_RESOLUTION), top / _BELOW_SETTLED)
    # A little headroom above the top, in log terms (a fifth of a decade).
    return bottom, top * 10**0.2


def _clip_log_axis(ax: Axes, series: Sequence[np.ndarray]) -> None:
    """Limit a log y-axis to the meaningful range of ``series`` (:func:`_log_limits`)."""
    lims = _log_limits(series)
    if lims is not None:
        ax.set_ylim(*lims)


def _auto_log(ax: Axes, series: Sequence[np.ndarray]) -> None:
    """Log y-axis, clipped to the meaningful range, when that spans > ``_LOG_DECADES``."""
    lims = _log_limits(series)
    if lims is not None and math.log10(lims[1] / lims[0]) > _LOG_DECADES:
        ax.set_yscale("log")
        ax.set_ylim(*lims)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(x * x, axis=-1))


# --------------------------------------------------------------------------- figures


def paths_figure(traj: Trajectory, title: str, *, max_points: int = MAX_POINTS) -> Figure:
    """``paths.png``'s figure: the robots' paths, their targets on top, the formation."""
    return _paths(traj, title, max_points)


def _paths(traj: Trajectory, title: str, max_points: int = MAX_POINTS) -> Figure:
    fig = Figure(figsize=(7.5, 7.0), layout="constrained")
    ax = fig.subplots()
    n_rob = len(traj.robots)
    n = traj.state.shape[0]
    idx = _stride_index(n, max_points)
    pos = traj.state[:, :, :2]
    # A robot that tracks well runs along its target: the paths go underneath, wide and
    # light, and each target on top of every path, dark and dashed in a white casing, so
    # that it stays visible where a path covers it.
    casing = [patheffects.withStroke(linewidth=3.2, foreground="white")]
    for i in range(n_rob):
        c = _color(i)
        p = pos[idx, i]
        ax.plot(p[:, 0], p[:, 1], color=c, lw=2.6, alpha=0.55, zorder=2, label=_label(traj, i))
        if n:
            start = pos[0, i]
            end = pos[-1, i]
            ax.plot(start[0], start[1], marker="o", mfc="none", color=c, ms=8, ls="none")
            ax.plot(end[0], end[1], marker="x", color=c, ms=9, mew=2, ls="none")
    for i in range(n_rob):
        tgt = traj.target[idx, i]
        if np.isfinite(tgt).any():
            ax.plot(
                tgt[:, 0],
                tgt[:, 1],
                color=_dark(_color(i)),
                lw=1.1,
                ls=_TARGET_DASH,
                zorder=4,
                path_effects=casing,
            )
    # Legend entries for the line and marker styles, drawn once in a neutral colour.
    ax.plot([], [], color="0.15", lw=1.1, ls=_TARGET_DASH, path_effects=casing, label="target path")
    if n:
        ax.plot([], [], marker="o", mfc="none", color="0.3", ls="none", label="start")
        ax.plot([], [], marker="x", color="0.3", mew=2, ls="none", label="end")

    if n_rob >= 2 and n:
        order = _chain_order(traj)
        instants = sorted({0, (n - 1) // 3, n - 1})
        for j, k in enumerate(instants):
            shade = str(0.55 - 0.45 * j / max(len(instants) - 1, 1))
            lab = "formation" if j == 0 else None
            if order is not None:
                closed = 3 <= len(order) <= _MAX_CLOSED_POLYGON
                cols = [*order, order[0]] if closed else order
                poly = pos[k, cols]
                ax.plot(poly[:, 0], poly[:, 1], color=shade, lw=1.0, ls=":", label=lab)
            else:
                for fi, pi in _followers(traj):
                    seg = pos[k, [pi, fi]]
                    ax.plot(seg[:, 0], seg[:, 1], color=shade, lw=1.0, ls=":", label=lab)
                    lab = None
            anchor = pos[k, 0]
            if np.isfinite(anchor).all():
                ax.annotate(
                    f"t={traj.t[k]:.3g} s",
                    xy=(anchor[0], anchor[1]),
                    xytext=(4, 4),
                    textcoords="offset points",
                    fontsize="x-small",
                    color=shade,
                )

    ax.set_aspect("equal", adjustable="datalim")
    fig.suptitle(f"{title}: robot paths in the plane")
    if n_rob > _INLINE_LEGEND_ROBOTS:
        fig.set_figwidth(fig.get_figwidth() + 1.5)
        fig.legend(loc="outside right upper", fontsize="small")
        _finish(ax, xlabel="x [m]", ylabel="y [m]", legend=False)
    else:
        _finish(ax, xlabel="x [m]", ylabel="y [m]")
    return fig


def _velocity_error(traj: Trajectory, title: str) -> Figure:
    n_rob = len(traj.robots)
    fig, axes = _grid_figure(n_rob, 1, width=8.0, row_height=2.2)
    idx = _stride_index(traj.t.shape[0])
    t = traj.t[idx]
    for i in range(n_rob):
        ax = axes[i, 0]
        ev = traj.error[idx, i, 2:4]
        ax.plot(t, ev[:, 0], color="C0", lw=1.2, label="$e_{v,x}$")
        ax.plot(t, ev[:, 1], color="C1", lw=1.2, label="$e_{v,y}$")
        _finish(
            ax,
            xlabel="t [s]" if i == n_rob - 1 else None,
            ylabel="$e_v$ [m/s]",
            title=_label(traj, i),
            legend=i == 0,
        )
    _suptitle(fig, f"{title}: velocity error $e_v$")
    return fig


def _position_error(traj: Trajectory, title: str) -> Figure:
    n_rob = len(traj.robots)
    fig, axes = _grid_figure(n_rob + 1, 1, width=8.0, row_height=2.2)
    idx = _stride_index(traj.t.shape[0])
    t = traj.t[idx]
    for i in range(n_rob):
        ax = axes[i, 0]
        ep = traj.error[idx, i, 0:2]
        ax.plot(t, ep[:, 0], color="C0", lw=1.2, label="$e_{p,x}$")
        ax.plot(t, ep[:, 1], color="C1", lw=1.2, label="$e_{p,y}$")
        _finish(ax, xlabel=None, ylabel="$e_p$ [m]", title=_label(traj, i), legend=i == 0)
    ax = axes[n_rob, 0]
    full = _norm(traj.error)
    norms = np.maximum(full[idx], _NORM_FLOOR)
    for i in range(n_rob):
        ax.semilogy(t, norms[:, i], color=_color(i), lw=1.2, label=_label(traj, i))
    _clip_log_axis(ax, [full[:, i] for i in range(n_rob)])
    _finish(ax, xlabel="t [s]", ylabel="‖e‖ [m, m/s]", title="full error norm ‖e‖")
    _suptitle(fig, f"{title}: position error $e_p$ and ‖e‖")
    return fig


def _link(traj: Trajectory, title: str) -> Figure:
    """What the channel and the loss policy did to each robot's commands."""
    n_rob = len(traj.robots)
    fig, axes = _grid_figure(n_rob, 1, width=8.0, row_height=1.9)
    t = traj.t[:-1]
    for i in range(n_rob):
        ax = axes[i, 0]
        age = traj.age[:, i].astype(float)
        age[age < 0] = np.nan  # braking: no command behind it
        ax.step(t, age, where="post", color="C0", lw=1.0, label="command age [ticks]")
        top = max(1.0, float(np.nanmax(age)) if np.isfinite(age).any() else 1.0)
        for code, color, label in ((FALLBACK_HOLD, "C1", "held"), (FALLBACK_BRAKE, "C3", "braked")):
            mask = traj.fallback[:, i] == code
            if mask.any():
                ax.fill_between(
                    t, 0, top, where=mask, step="post", color=color, alpha=0.3, lw=0, label=label
                )
        if traj.tainted[:, i].any():
            ax.fill_between(
                t,
                0,
                top,
                where=traj.tainted[:, i],
                step="post",
                color="C4",
                alpha=0.3,
                lw=0,
                label="biased payload",
            )
        _finish(
            ax,
            xlabel="t [s]" if i == n_rob - 1 else None,
            ylabel="ticks",
            title=_label(traj, i),
            legend=True,
        )
    _suptitle(fig, f"{title}: link faults and loss policy")
    return fig


def _relative_position(traj: Trajectory, title: str) -> Figure:
    pairs = _followers(traj)
    fig, axes = _grid_figure(len(pairs), 2, width=11.0, row_height=2.4)
    idx = _stride_index(traj.t.shape[0])
    t = traj.t[idx]
    for r, (fi, pi) in enumerate(pairs):
        rel = traj.state[idx, fi, 0:2] - traj.state[idx, pi, 0:2]
        d = traj.offset[idx, fi]
        last = r == len(pairs) - 1
        for j, axis in enumerate("xy"):
            ax = axes[r, j]
            ax.plot(t, rel[:, j], color=_color(fi), lw=1.4, label=f"${axis}^i - {axis}^{{i-1}}$")
            ax.plot(t, d[:, j], color="k", lw=1.0, ls="--", label=f"$d_{axis}(t)$")
            _finish(
                ax,
                xlabel="t [s]" if last else None,
                ylabel=f"Δ{axis} [m]",
                title=f"{traj.robots[fi]} − {traj.robots[pi]}, {axis}-axis",
                legend=r == 0,
            )
    _suptitle(fig, f"{title}: relative position of each follower to its predecessor")
    return fig


def _control_norm(
    traj: Trajectory, title: str, eta: dict[str, float | None], sigma: dict[str, float]
) -> Figure:
    n_rob = len(traj.robots)
    fig, axes = _grid_figure(n_rob, 1, width=8.0, row_height=2.3)
    idx = _stride_index(traj.u.shape[0])
    t = traj.t[: traj.u.shape[0]][idx]
    u = _norm(traj.u[idx])
    ufb = _norm(traj.u_fb[idx])
    for i, robot in enumerate(traj.robots):
        ax = axes[i, 0]
        ax.plot(t, u[:, i], color="C0", lw=1.3, label="‖u‖")
        ax.plot(t, ufb[:, i], color="C1", lw=1.1, ls="-", alpha=0.85, label="‖K e‖")
        series = [u[:, i], ufb[:, i]]
        e = eta.get(robot)
        if e is not None:
            ax.axhline(e, color="C3", lw=1.0, ls="--", label=f"η = {e:.3g}")
            series.append(np.array([e]))
            s = sigma.get(robot)
            if s is not None and traj.follows[i] != "":
                ax.axhline(e + s, color="C4", lw=1.0, ls="-.", label=f"η + σ = {e + s:.3g}")
                series.append(np.array([e + s]))
        _auto_log(ax, series)
        _finish(
            ax,
            xlabel="t [s]" if i == n_rob - 1 else None,
            ylabel="norm [m/s²]",
            title=_label(traj, i),
        )
    _suptitle(fig, f"{title}: control input norms ‖u‖ and ‖K e‖")
    return fig


def _inputs(traj: Trajectory, title: str, limits: tuple[float, float] | None = None) -> Figure:
    n_rob = len(traj.robots)
    fig, axes = _grid_figure(n_rob, 2, width=11.0, row_height=2.2, legend_in=_INPUT_LEGEND_IN)
    idx = _stride_index(traj.cmd.shape[0])
    # The zero-order hold shows as steps; once decimated they are below a pixel wide.
    style = "steps-post" if idx.size == traj.cmd.shape[0] else "default"
    marked = False
    for i in range(n_rob):
        last = i == n_rob - 1
        for j, (sym, ylabel) in enumerate(_INPUTS):
            ax = axes[i, j]
            limit = None if limits is None else limits[j]
            panel = _input_panel(
                ax, traj, i, j, idx, limit, color=_color(i), style=style, unit=_INPUT_UNITS[j]
            )
            marked |= panel.marked
            _finish(
                ax,
                xlabel="t [s]" if last else None,
                ylabel=ylabel,
                title=f"{_label(traj, i)}: {sym}{panel.title_note(_INPUT_UNITS[j])}",
                legend=False,
            )
    _input_legend(fig, limits, marked)
    what = "with the plant's limits" if limits is not None else "(limits not known)"
    _suptitle(fig, f"{title}: applied and requested inputs (a, ω) {what}")
    return fig


#: Inches at the bottom of an inputs figure for its legend.
_INPUT_LEGEND_IN = 0.45


def _input_legend(fig: Figure, limits: tuple[float, float] | None, marked: bool) -> None:
    """The legend of the inputs' styles, once for the figure, in a neutral colour."""
    grey = "0.35"
    handles = [
        Line2D([], [], color=grey, lw=2.2, alpha=0.3, label="requested"),
        Line2D([], [], color=grey, lw=1.0, label="applied"),
    ]
    if limits is not None:
        a, w = limits
        handles.append(
            Line2D(
                [],
                [],
                color=_LIMIT_COLOR,
                lw=_LIMIT_LW,
                ls=_LIMIT_DASH,
                label=f"plant's limit (±{a:g} m/s², ±{w:g} rad/s)",
            )
        )
    if marked:
        handles.append(
            Line2D(
                [],
                [],
                ls="none",
                marker="^",
                ms=6,
                color=grey,
                mec="k",
                mew=0.6,
                label="request beyond the axis: along its edge, ▲/▼ at each run's largest "
                "(value of the largest beside it)",
            )
        )
    fig.legend(
        handles=handles,
        loc="lower center",
        ncols=2,
        fontsize="small",
        frameon=False,
        bbox_to_anchor=(0.5, 0.0),
    )


@dataclass(frozen=True)
class _Panel:
    """What an input's panel showed: its limit in range or off scale, off-axis requests."""

    limit: float | None
    limit_shown: bool
    marked: bool

    def title_note(self, unit: str) -> str:
        """Said in the panel's title when the limit lines are not in the panel."""
        if self.limit is None or self.limit_shown:
            return ""
        return f" (limit ±{self.limit:g} {unit} off scale)"


def _input_range(
    applied: np.ndarray, requested: np.ndarray, limit: float | None
) -> tuple[float, float, bool]:
    """The y-range of an input's panel, and whether the limit lines are in it.

    The range holds the applied command (always within the limit) and the requests up to
    the limit, never a request beyond it: one spike the plant clipped (f2's ω request of
    69 rad/s against 3 rad/s in §5.2) would otherwise squash the applied trace to a line.
    The limit lines are in range when the commands come within :data:`_LIMIT_REACH` of
    them; the range then reaches the limit on that side.
    """
    vals = applied[np.isfinite(applied)]
    if limit is not None:
        req = requested[np.isfinite(requested)]
        vals = np.concatenate([vals, np.clip(req, -limit, limit)])
    if not vals.size:
        top = 1.0 if limit is None else limit
        return -top * (1 + _INPUT_PAD), top * (1 + _INPUT_PAD), limit is not None
    lo, hi = float(vals.min()), float(vals.max())
    shown = False
    if limit is not None:
        if hi >= limit / _LIMIT_REACH:
            hi, shown = max(hi, limit), True
        if lo <= -limit / _LIMIT_REACH:
            lo, shown = min(lo, -limit), True
    span = hi - lo
    if span <= 0.0:  # a constant command: a band around it
        span = max(abs(hi), 1e-3 if limit is None else limit / 10)
    return lo - _INPUT_PAD * span, hi + _INPUT_PAD * span, shown


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of every run of ``True`` in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(
        zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True)
    )


def _input_panel(
    ax: Axes,
    traj: Trajectory,
    i: int,
    j: int,
    idx: np.ndarray,
    limit: float | None,
    *,
    color: str,
    style: str,
    unit: str,
) -> _Panel:
    """Robot ``i``'s input ``j`` (0: a, 1: ω): requested, applied, limits, clipped requests.

    Requests beyond the axis are drawn along its edge and marked there, at the largest
    request of each run of such ticks, by ▲ (above) or ▼ (below), with the value of the
    largest beside it; the figure's legend says so (:func:`_input_legend`). They are found
    on every tick, not only the decimated ones.
    """
    n = traj.cmd.shape[0]
    t_all = traj.t[:n]
    applied = traj.cmd[:, i, j]
    requested = traj.requested[:, i, j]
    lo, hi, shown = _input_range(applied, requested, limit)
    t = t_all[idx]
    ax.plot(t, np.clip(requested[idx], lo, hi), color=color, lw=2.2, alpha=0.3, drawstyle=style)
    ax.plot(t, applied[idx], color=color, lw=1.0, drawstyle=style)
    if limit is not None and shown:
        ax.axhline(limit, color=_LIMIT_COLOR, lw=_LIMIT_LW, ls=_LIMIT_DASH)
        ax.axhline(-limit, color=_LIMIT_COLOR, lw=_LIMIT_LW, ls=_LIMIT_DASH)
    ok = np.isfinite(requested)
    marks: list[tuple[float, float, float, str]] = []  # (|request|, t, edge, marker)
    for mask, edge, marker in ((ok & (requested > hi), hi, "^"), (ok & (requested < lo), lo, "v")):
        for start, stop in _runs(mask):
            k = start + int(np.argmax(np.abs(requested[start:stop])))
            marks.append((abs(float(requested[k])), float(t_all[k]), edge, marker))
    if marks:
        marks.sort(reverse=True)
        for marker in ("^", "v"):
            pts = [(m[1], m[2]) for m in marks[:_MAX_MARKS] if m[3] == marker]
            if pts:
                ax.plot(
                    [p[0] for p in pts],
                    [p[1] for p in pts],
                    ls="none",
                    marker=marker,
                    ms=6,
                    color=color,
                    mec="k",
                    mew=0.6,
                    clip_on=False,
                    zorder=5,
                )
        size, t_peak, edge, marker = marks[0]
        up = marker == "^"
        ax.annotate(
            f"{size if up else -size:.3g} {unit}",
            xy=(t_peak, edge),
            xytext=(6, -11 if up else 4),
            textcoords="offset points",
            fontsize="x-small",
            annotation_clip=False,
        )
    ax.set_ylim(lo, hi)
    return _Panel(limit=limit, limit_shown=shown, marked=bool(marks))
