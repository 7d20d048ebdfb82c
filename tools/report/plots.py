"""PNG figures of a run: the analogues of the paper's Figs. 4–15.

:func:`make_plots` draws, from a :class:`platoon.protocol.trajectory.Trajectory`:

=========================  =============================================  ==============
file                       content                                        paper
=========================  =============================================  ==============
``paths.png``              x–y paths, targets dashed, formation polygons  Figs. 5, 7, 11, 15
``velocity_error.png``     ``e_v`` (x, y) vs time, one subplot per robot  Figs. 4, 10, 14
``position_error.png``     ``e_p`` (x, y) per robot, and ``‖e‖`` (log)    —
``relative_position.png``  follower − predecessor against ``d(t)``        Figs. 8, 9, 13
``control_norm.png``       ``‖u‖`` and ``‖K e‖`` per robot, with ``η``    Figs. 6, 12
``inputs.png``             applied and requested ``(a, ω)`` per robot     —
``link.png``               command age, held and braked ticks per robot   —
=========================  =============================================  ==============

``relative_position.png`` is skipped when the run has no follower, ``link.png`` when
every command was the agent's own, on time (no fault or loss acted). The figures use the
object-oriented :class:`matplotlib.figure.Figure` API only: no pyplot, no global state,
no backend switch (``savefig`` renders PNG with Agg). Long runs are decimated by a
stride to at most :data:`MAX_POINTS` points per line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, Trajectory

__all__ = ["MAX_POINTS", "make_plots"]

#: Most points drawn per line; longer series are decimated by a stride.
MAX_POINTS = 5000

#: Floor of the log-scale error norm (an exact zero has no logarithm).
_NORM_FLOOR = 1e-16

#: A log y-axis is used when the positive data span more than this many decades.
_LOG_DECADES = 3.0

#: Formations of up to this many robots are drawn as closed polygons (the paper's
#: triangle); longer chains as the open line leader → f1 → f2 → ….
_MAX_CLOSED_POLYGON = 4

#: Above this many robots the legend of ``paths.png`` goes outside the axes.
_INLINE_LEGEND_ROBOTS = 4

_DPI = 110
_COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")


def make_plots(
    traj: Trajectory,
    out_dir: Path,
    *,
    title: str,
    eta: dict[str, float | None] | None = None,
    sigma: dict[str, float] | None = None,
) -> list[Path]:
    """Write the PNG figures of a run into ``out_dir``.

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

    Returns
    -------
    list of Path
        The files written, in the order of the table in the module docstring.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    eta = eta or {}
    sigma = sigma or {}

    figures: list[tuple[str, Figure]] = [
        ("paths.png", _paths(traj, title)),
        ("velocity_error.png", _velocity_error(traj, title)),
        ("position_error.png", _position_error(traj, title)),
    ]
    if _followers(traj):
        figures.append(("relative_position.png", _relative_position(traj, title)))
    figures.append(("control_norm.png", _control_norm(traj, title, eta, sigma)))
    figures.append(("inputs.png", _inputs(traj, title)))
    if traj.fallback.any() or traj.age.any() or traj.tainted.any():
        figures.append(("link.png", _link(traj, title)))

    written: list[Path] = []
    for name, fig in figures:
        path = out_dir / name
        fig.savefig(path, dpi=_DPI)
        written.append(path)
    return written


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
    nrows: int, ncols: int, *, width: float, row_height: float
) -> tuple[Figure, np.ndarray]:
    """A figure of ``nrows × ncols`` axes (shared x) with fixed margins in inches."""
    height = _TOP_IN + _BOTTOM_IN + row_height * nrows
    axes_h = (height - _TOP_IN - _BOTTOM_IN - (nrows - 1) * _HGAP_IN) / nrows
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
            "bottom": _BOTTOM_IN / height,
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


def _auto_log(ax: Axes, series: Sequence[np.ndarray]) -> None:
    """Log y-axis when the positive finite data span more than ``_LOG_DECADES``."""
    vals = np.concatenate([np.ravel(s) for s in series]) if series else np.empty(0)
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size and math.log10(vals.max() / vals.min()) > _LOG_DECADES:
        ax.set_yscale("log")


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(x * x, axis=-1))


# --------------------------------------------------------------------------- figures


def _paths(traj: Trajectory, title: str) -> Figure:
    fig = Figure(figsize=(7.5, 7.0), layout="constrained")
    ax = fig.subplots()
    n_rob = len(traj.robots)
    n = traj.state.shape[0]
    idx = _stride_index(n)
    pos = traj.state[:, :, :2]
    for i in range(n_rob):
        c = _color(i)
        p = pos[idx, i]
        ax.plot(p[:, 0], p[:, 1], color=c, lw=1.5, label=_label(traj, i))
        tgt = traj.target[idx, i]
        if np.isfinite(tgt).any():
            ax.plot(tgt[:, 0], tgt[:, 1], color=c, lw=1.0, ls="--", alpha=0.7)
        if n:
            start = pos[0, i]
            end = pos[-1, i]
            ax.plot(start[0], start[1], marker="o", mfc="none", color=c, ms=8, ls="none")
            ax.plot(end[0], end[1], marker="x", color=c, ms=9, mew=2, ls="none")
    # Legend entries for the line and marker styles, drawn once in a neutral colour.
    ax.plot([], [], color="0.3", lw=1.0, ls="--", label="target path")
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
    norms = np.maximum(_norm(traj.error[idx]), _NORM_FLOOR)
    for i in range(n_rob):
        ax.semilogy(t, norms[:, i], color=_color(i), lw=1.2, label=_label(traj, i))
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


def _inputs(traj: Trajectory, title: str) -> Figure:
    n_rob = len(traj.robots)
    fig, axes = _grid_figure(n_rob, 2, width=11.0, row_height=2.2)
    idx = _stride_index(traj.cmd.shape[0])
    t = traj.t[: traj.cmd.shape[0]][idx]
    cmd = traj.cmd[idx]
    req = traj.requested[idx]
    names = (("a", "a [m/s²]"), ("ω", "ω [rad/s]"))
    # The zero-order hold shows as steps; once decimated they are below a pixel wide.
    style = "steps-post" if idx.size == traj.cmd.shape[0] else "default"
    for i in range(n_rob):
        c = _color(i)
        last = i == n_rob - 1
        for j, (sym, ylabel) in enumerate(names):
            ax = axes[i, j]
            ax.plot(
                t,
                req[:, i, j],
                color=c,
                lw=2.2,
                alpha=0.3,
                drawstyle=style,
                label=f"{sym} requested",
            )
            ax.plot(t, cmd[:, i, j], color=c, lw=1.0, drawstyle=style, label=f"{sym} applied")
            _finish(
                ax,
                xlabel="t [s]" if last else None,
                ylabel=ylabel,
                title=f"{_label(traj, i)}: {sym}",
                legend=i == 0,
            )
    _suptitle(fig, f"{title}: applied and requested inputs (a, ω)")
    return fig
