"""Where the error-dynamics theorems' hypotheses hold, tick by tick, and their windows.

Theorems 1, 2, 4 and 5 and the noise bounds (theory.md §3–§4, docs/theory-notes.md §7)
hold for the continuous-time error dynamics ``ė = Ae + Bu − Bs + φ`` with the law's own
``u``. Over step ``k`` (``[t_k, t_{k+1})``) those dynamics are the run's when every
hypothesis below holds for the robot:

==================  ===============================================================
name                holds over step ``k`` when
==================  ===============================================================
``recorded``        the step is in the trajectory (a salvaged log may miss ticks)
``v_min``           ``|v(t_k)| ≥ v_min``: the (a, ω) map is exact (theory.md §2)
``no_saturation``   the world applied the requested ``(a, ω)`` unclipped
``speed_limit``     ``|v(t_{k+1})|`` is below the plant's speed limit (no clipping), and
                    so is a follower's predecessor's (its ``s`` is ``M(θ,v)·(a, ω)``
                    only while its speed is not clipped)
``own_command``     the world applied the law's command, not its loss policy
``fresh_command``   the command answers tick ``k``'s own measurement (age 0)
``unbiased``        the command derives from an unbiased payload
``odometry``        the robot's measured heading and speed are exact (no heading or
                    speed noise: the noise model of the bounds is ``δ`` on ``e`` only)
``assumption2``     follower only: the predecessor's ``‖s(t_k)‖ ≤ σ`` (Assumption 2); for
                    a follower that feeds its predecessor's command forward (the
                    string-stable law), ``‖s(t_k) − u_fed(t_k)‖ ≤ σ`` (Assumption 2′),
                    with ``u_fed`` the predecessor's ``u`` that the applied command fed
                    forward (the predecessor's reply named by its ``lead_k``)
==================  ===============================================================

The offset term ``φ = −ḋ`` is not a hypothesis: the bounds carry it
(:mod:`platoon.tools.verdict.bounds`). A *window* is a maximal run of steps where every
hypothesis holds; the checks restart on each window from the state at its start.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_NONE, Trajectory

__all__ = [
    "DEPENDENT",
    "HYPOTHESES",
    "Hypotheses",
    "Window",
    "evaluate",
    "fed_forward",
    "nanmax",
    "norms",
    "odometry_noise",
    "speed_clipped",
    "windows_of",
]

#: The hypotheses that the error's own size decides (through the law's command and the
#: robot's speed): inside its invariant set the theorem itself implies them, so where they
#: fail there the theorem's conclusion failed (docs/verdicts.md, "Divergence").
DEPENDENT: tuple[str, ...] = ("v_min", "no_saturation", "speed_limit")

#: The hypotheses, in the order they are reported.
HYPOTHESES: tuple[str, ...] = (
    "recorded",
    "v_min",
    "no_saturation",
    "speed_limit",
    "own_command",
    "fresh_command",
    "unbiased",
    "odometry",
    "assumption2",
)


@dataclass(frozen=True)
class Window:
    """Steps ``start … end−1`` where every hypothesis holds; states ``start … end``."""

    start: int
    end: int

    @property
    def steps(self) -> int:
        """Number of steps in the window."""
        return self.end - self.start


@dataclass(frozen=True)
class Hypotheses:
    """The hypotheses of one robot over one run.

    Attributes
    ----------
    ok : ndarray of bool, shape (T,)
        Every hypothesis holds over step ``k``.
    failed : dict
        Hypothesis name → number of steps on which it failed.
    windows : tuple of Window
        Maximal runs of ``ok`` steps, in order.
    ticks : int
        Steps in the run, ``T``.
    holds : dict
        Hypothesis name → whether it holds over each step (shape (T,)).
    """

    ok: np.ndarray
    failed: dict[str, int]
    windows: tuple[Window, ...]
    ticks: int
    holds: dict[str, np.ndarray]

    @property
    def coverage(self) -> float:
        """Fraction of the run's steps inside a window."""
        return float(np.count_nonzero(self.ok)) / self.ticks if self.ticks else 0.0

    def why_not(self) -> str:
        """The failed hypotheses, most frequent first, as ``name on x % of the run``."""
        parts = [
            f"{name} failed on {n / self.ticks:.1%} of the run"
            for name, n in sorted(self.failed.items(), key=lambda kv: -kv[1])
            if n
        ]
        return "; ".join(parts) if parts else "every hypothesis held"


def norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norms along the last axis (``‖e‖`` of every row)."""
    return np.sqrt(np.sum(x * x, axis=-1))


def nanmax(x: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """``np.nanmax`` that gives NaN for an all-NaN slice (a log without ticks) silently."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmax(x, axis=axis)


def speed_clipped(traj: Trajectory, col: int, limit: float) -> np.ndarray:
    """Steps after which robot ``col``'s ``|v|`` sits at the plant's speed limit (clipped)."""
    return np.abs(traj.state[1:, col, 3]) >= limit


def windows_of(ok: np.ndarray) -> tuple[Window, ...]:
    """Maximal runs of ``True`` in ``ok``."""
    padded = np.concatenate(([False], ok.astype(bool), [False]))
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return tuple(Window(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2], strict=True))


def evaluate(
    scenario: Scenario, traj: Trajectory, robot_id: str, disturbance: str = "acceleration"
) -> Hypotheses:
    """Evaluate every hypothesis of robot ``robot_id`` on every step of ``traj``.

    Parameters
    ----------
    scenario : Scenario
        The scenario that was run (limits, ``v_min``, ``σ``, the sensor model).
    traj : Trajectory
        The run, with true errors and accelerations filled in.
    robot_id : str
        Which robot.
    disturbance : {"acceleration", "unannounced"}
        What Assumption 2 bounds, from the law the robot is held to
        (:class:`platoon.tools.verdict.claims.Claims`): the predecessor's acceleration, or
        its part that the command the follower fed forward did not announce.

    Returns
    -------
    Hypotheses
    """
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    v_now = traj.state[:-1, i, 3]
    # NaN compares False everywhere: a missing tick fails "recorded" and nothing else.
    recorded = ~(
        np.any(np.isnan(traj.state[:-1, i, :]), axis=1)
        | np.any(np.isnan(traj.state[1:, i, :]), axis=1)
        | np.any(np.isnan(traj.cmd[:, i, :]), axis=1)
    )
    holds = {
        "recorded": recorded,
        "v_min": ~(np.abs(v_now) < robot.v_min),
        "no_saturation": ~np.any(traj.cmd[:, i, :] != traj.requested[:, i, :], axis=1),
        "speed_limit": ~speed_clipped(traj, i, scenario.limits.speed),
        "own_command": traj.fallback[:, i] == FALLBACK_NONE,
        "fresh_command": traj.age[:, i] == 0,
        "unbiased": ~traj.tainted[:, i],
        "odometry": np.full(traj.ticks, not odometry_noise(scenario)),
    }
    if robot.is_leader:
        holds["assumption2"] = np.ones(traj.ticks, dtype=bool)
    else:
        j = traj.column(robot.follows)
        s = traj.accel[:, j, :]
        if disturbance == "unannounced":
            # What was fed forward, unknown (NaN) made infinite: Assumption 2′ fails there.
            s = s - np.nan_to_num(fed_forward(traj, i), nan=np.inf)
        holds["assumption2"] = ~(norms(s) > robot.sigma)
        holds["speed_limit"] &= ~speed_clipped(traj, j, scenario.limits.speed)
    ok = np.logical_and.reduce([holds[name] for name in HYPOTHESES])
    # A missing step counts against "recorded" only, not against what could not be seen.
    failed = {name: int(np.count_nonzero(recorded & ~holds[name])) for name in HYPOTHESES}
    failed["recorded"] = int(np.count_nonzero(~recorded))
    return Hypotheses(ok=ok, failed=failed, windows=windows_of(ok), ticks=traj.ticks, holds=holds)


def fed_forward(traj: Trajectory, col: int) -> np.ndarray:
    """What robot ``col``'s applied command fed forward, per step (shape (T, 2)).

    The command applied over step ``k`` answers the measurement of tick ``k − age``; its
    reply names the predecessor's command it added (``reply_lead``), whose ``u`` is the
    predecessor's reply to that tick. Nothing fed forward is ``0``; where it cannot be
    known (braking, an unrecorded reply, a lead the predecessor never sent) it is NaN,
    so that Assumption 2′ fails there.
    """
    T = traj.ticks
    j = traj.robots.index(traj.follows[col])
    answered = np.arange(T) - traj.age[:, col]
    known = (traj.fallback[:, col] != FALLBACK_BRAKE) & (answered >= 0) & (answered < T)
    out = np.full((T, 2), np.nan)
    k = np.flatnonzero(known)
    lead = traj.reply_lead[answered[k], col]
    replied = traj.replies[answered[k], col] > 0
    none = replied & (lead == -1)
    out[k[none]] = 0.0
    some = replied & (lead >= 0) & (lead < T)
    sent = traj.replies[lead[some], j] > 0
    out[k[some][sent]] = traj.reply[lead[some][sent], j, 2:4]
    return out


def odometry_noise(scenario: Scenario) -> bool:
    """The sensors add noise to the robots' own heading or speed."""
    s = scenario.sensors
    return s.heading.dist != "none" or s.speed.dist != "none"
