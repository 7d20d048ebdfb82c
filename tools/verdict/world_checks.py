r"""Checks of the world itself: its sensors and its plant, computed again (docs/verdicts.md).

The theorems are about the unicycle of theory.md §1 measured with the noise the scenario
declares. Two checks confirm that the world simulated exactly that, for each robot, from
the trajectory alone (so from a log too):

- ``sensors``: every measurement an agent received lies within the scenario's noise model
  of the true relative measurement: ``δ = meas − truth`` in ``[low, high]`` per component
  for uniform noise, ``0`` for none (theory.md §3's ``Δe`` rests on it). Truth is the
  leader's absolute, a follower's relative position and Cartesian velocity and each
  robot's own heading and speed at the measurement's tick. Measurements the channel
  biased on purpose (a ``corrupt`` fault) are left out; normal noise is unbounded, so
  nothing can lie outside it and the check is not applicable.
- ``plant``: each step of the recorded motion is the classical RK4 step of eq. (3) under
  the applied input (which is the requested one clipped to ``[limits]``), with ``|v|``
  clipped to the speed limit and ``θ`` wrapped to ``(−π, π]`` afterwards.

Both are this module's own computations; the tolerance is float rounding only: each value
is within ``64·ε·S`` of the world's, ``ε = 2⁻⁵³`` and ``S`` the sum of the absolute values of
the terms it is computed from (the argument of :mod:`.conformance`).
"""

from __future__ import annotations

import math

import numpy as np

from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict.conformance import TOLERANCE_ULPS
from platoon.tools.verdict.records import Check
from platoon.tools.verdict.status import FAILED, NOT_APPLICABLE, NOT_EVALUATED, PASSED

__all__ = ["plant_check", "sensors_check"]

_EPS = float(np.finfo(np.float64).eps) / 2.0
_TOL = TOLERANCE_ULPS * _EPS
_MEAS = ("pos_x", "pos_y", "vel_x", "vel_y", "theta", "v")


def _truth(traj: Trajectory, i: int, j: int | None) -> np.ndarray:
    """The noise-free measurement of robot ``i`` (following ``j``) at every tick 0..T−1."""
    s = traj.state[:-1]
    x, y, th, v = (s[:, i, c] for c in range(4))
    vx, vy = v * np.cos(th), v * np.sin(th)
    if j is not None:
        xj, yj, thj, vj = (s[:, j, c] for c in range(4))
        x, y = x - xj, y - yj
        vx, vy = vx - vj * np.cos(thj), vy - vj * np.sin(thj)
    return np.stack([x, y, vx, vy, th, v], axis=1)


def _size(traj: Trajectory, i: int, j: int | None) -> np.ndarray:
    """The magnitudes the true measurement is computed from, for its rounding tolerance."""
    s = np.abs(traj.state[:-1])
    mag = np.stack([s[:, i, 0], s[:, i, 1], s[:, i, 3], s[:, i, 3], s[:, i, 2], s[:, i, 3]], 1)
    if j is not None:
        mag = mag + np.stack(
            [s[:, j, 0], s[:, j, 1], s[:, j, 3], s[:, j, 3], 0 * s[:, j, 3], 0 * s[:, j, 3]], 1
        )
    return mag


def sensors_check(scenario: Scenario, traj: Trajectory, robot_id: str) -> Check:
    """The ``sensors`` check of robot ``robot_id``.

    ``value`` is the largest ``|δ − m|/(w/2 + tol)`` over the components, with ``m`` and
    ``w`` the noise range's midpoint and width: ``≤ 1`` lies within the model.
    """
    robot = scenario.robot(robot_id)
    sens = scenario.sensors
    specs = (sens.position,) * 2 + (sens.velocity,) * 2 + (sens.heading, sens.speed)
    if any(sp.dist == "normal" for sp in specs):
        return Check(
            "sensors",
            robot_id,
            NOT_APPLICABLE,
            None,
            None,
            0.0,
            "not applicable: normal noise is unbounded, no measurement lies outside it",
            None,
        )
    i = traj.column(robot_id)
    j = None if robot.is_leader else traj.column(robot.follows)  # type: ignore[arg-type]
    meas = traj.meas[:, i, :]
    use = ~np.isnan(meas[:, 0]) & ~traj.meas_biased[:, i] & ~np.isnan(traj.state[:-1, i, 0])
    if j is not None:
        use &= ~np.isnan(traj.state[:-1, j, 0])
    k = np.flatnonzero(use)
    if not k.size:
        return Check(
            "sensors", robot_id, NOT_EVALUATED, None, 1.0, 0.0, "no measurement was recorded", None
        )
    delta = meas[k] - _truth(traj, i, j)[k]
    low = np.array([getattr(sp, "low", 0.0) if sp.dist == "uniform" else 0.0 for sp in specs])
    high = np.array([getattr(sp, "high", 0.0) if sp.dist == "uniform" else 0.0 for sp in specs])
    tol = _TOL * (_size(traj, i, j)[k] + np.abs(meas[k]) + math.pi * np.array([0, 0, 0, 0, 1, 0]))
    # |δ − midpoint| against half the range plus the tolerance: a ratio ≤ 1 is inside.
    dev = np.abs(delta - 0.5 * (low + high))
    room = 0.5 * (high - low) + tol
    ratio = np.divide(dev, room, out=np.where(dev > 0, np.inf, 0.0), where=room > 0)
    out = dev - room
    worst = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    value = float(ratio[worst])
    bad = np.flatnonzero((out > 0).any(axis=1))
    dt = scenario.sim.dt
    if bad.size:
        n = int(bad[0])
        c = int(np.argmax(out[n]))
        at = float(k[n] * dt)
        note = (
            f"first violated at t = {at:.2f} s (tick {int(k[n])}): the {_MEAS[c]} noise "
            f"{delta[n, c]:.6g} is outside the scenario's [{low[c]:g}, {high[c]:g}]; "
            f"{bad.size} of {k.size} measurements are"
        )
        return Check("sensors", robot_id, FAILED, value, 1.0, k.size / traj.ticks, note, at)
    note = (
        f"every one of {k.size} measurements lies within the scenario's noise model of the "
        "true measurement (value: the largest distance from the range's midpoint over its "
        "half-width; 1 = at an edge)"
    )
    return Check("sensors", robot_id, PASSED, value, 1.0, k.size / traj.ticks, note, None)


def _rk4(state: np.ndarray, a: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """One RK4 step of eq. (3) under held ``(a, ω)``, before clipping and wrapping."""
    x, y, th, v = (state[:, c] for c in range(4))
    h2 = 0.5 * dt
    th2, v2 = th + h2 * w, v + h2 * a
    th4, v4 = th + dt * w, v + dt * a
    # Simpson's rule: RK4's second and third stages coincide for a held input.
    xn = x + dt / 6.0 * (v * np.cos(th) + 4.0 * v2 * np.cos(th2) + v4 * np.cos(th4))
    yn = y + dt / 6.0 * (v * np.sin(th) + 4.0 * v2 * np.sin(th2) + v4 * np.sin(th4))
    return np.stack([xn, yn, th + dt * w, v + dt * a], axis=1)


def plant_check(scenario: Scenario, traj: Trajectory, robot_id: str) -> Check:
    """The ``plant`` check of robot ``robot_id``."""
    i = traj.column(robot_id)
    lim = scenario.limits
    dt = scenario.sim.dt
    s0, s1 = traj.state[:-1, i], traj.state[1:, i]
    cmd, req = traj.cmd[:, i], traj.requested[:, i]
    use = ~(np.isnan(s0).any(1) | np.isnan(s1).any(1) | np.isnan(cmd).any(1) | np.isnan(req).any(1))
    k = np.flatnonzero(use)
    if not k.size:
        return Check("plant", robot_id, NOT_EVALUATED, None, 1.0, 0.0, "no step was recorded", None)
    a = np.clip(req[k, 0], -lim.accel, lim.accel)
    w = np.clip(req[k, 1], -lim.omega, lim.omega)
    sat_err = np.abs(cmd[k] - np.stack([a, w], 1))
    nxt = _rk4(s0[k], a, w, dt)
    nxt[:, 3] = np.clip(nxt[:, 3], -lim.speed, lim.speed)
    diff = np.abs(s1[k] - nxt)
    diff[:, 2] = np.abs(np.remainder(s1[k, 2] - nxt[:, 2] + math.pi, 2 * math.pi) - math.pi)
    speed = np.maximum(np.abs(s0[k, 3]), np.abs(nxt[:, 3])) + dt * np.abs(a)
    tol = _TOL * np.stack(
        [
            np.abs(s0[k, 0]) + dt * speed,
            np.abs(s0[k, 1]) + dt * speed,
            np.abs(s0[k, 2]) + math.pi + dt * np.abs(w),
            np.abs(s0[k, 3]) + dt * np.abs(a),
        ],
        1,
    )
    within = np.divide(diff, tol, out=np.where(diff > 0, np.inf, 0.0), where=tol > 0)
    ratio = np.hstack([within, np.where(sat_err > 0, np.inf, 0.0)])
    value = float(np.max(ratio))
    bad = np.flatnonzero((ratio > 1.0).any(axis=1))
    names = ("x", "y", "theta", "v", "applied a", "applied omega")
    if bad.size:
        n = int(bad[0])
        c = int(np.argmax(ratio[n]))
        at = float(k[n] * dt)
        what = (
            f"{names[c]} after the step is {s1[k[n], c]:.9g}, RK4 gives {nxt[n, c]:.9g}"
            if c < 4
            else f"the {names[c]} {cmd[k[n], c - 4]:.9g} is not the request "
            f"{req[k[n], c - 4]:.9g} clipped to the limits"
        )
        note = (
            f"first violated at t = {at:.2f} s (step {int(k[n])}): {what}; "
            f"{bad.size} of {k.size} steps"
        )
        return Check("plant", robot_id, FAILED, value, 1.0, k.size / traj.ticks, note, at)
    note = (
        f"each of {k.size} steps is the RK4 step of eq. (3) under the applied input, which is "
        "the request clipped to the limits (value: the largest difference over its rounding "
        "tolerance)"
    )
    return Check("plant", robot_id, PASSED, value, 1.0, k.size / traj.ticks, note, None)
