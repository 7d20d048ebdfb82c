"""Unicycle plant: dynamics, RK4 under zero-order hold, and the physical limits.

The plant owns the limits (theory.md §1): it saturates ``|a|`` and ``|ω|`` before
each step, clips ``|v|`` after it, and counts every saturation per robot. Agents do
not clamp.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Limits", "Plant", "SaturationCounts", "unicycle_rhs", "wrap_angle", "wrap_scalar"]

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class Limits:
    """Physical actuator and speed limits of every robot.

    Attributes
    ----------
    accel : float
        ``|a|`` max, m/s².
    omega : float
        ``|ω|`` max, rad/s.
    speed : float
        ``|v|`` max, m/s.
    """

    accel: float
    omega: float
    speed: float


@dataclass(frozen=True, slots=True)
class SaturationCounts:
    """How many ticks each limit was active for one robot."""

    accel: int
    omega: int
    speed: int

    @property
    def total(self) -> int:
        """Sum over the three limits."""
        return self.accel + self.omega + self.speed

    def to_dict(self) -> dict[str, int]:
        """JSON-friendly form."""
        return {"accel": self.accel, "omega": self.omega, "speed": self.speed, "total": self.total}


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap angles to the interval (−π, π].

    ``π − ((π − θ) mod 2π)`` maps ``−π`` to ``π``, which a plain ``remainder`` would not.
    """
    return np.pi - np.remainder(np.pi - theta, _TWO_PI)


def wrap_scalar(theta: float) -> float:
    """:func:`wrap_angle` of one float, bit for bit: Python's float ``%`` is numpy's
    ``remainder`` (both take ``fmod`` and add the divisor when the signs differ)."""
    return math.pi - (math.pi - theta) % _TWO_PI


def unicycle_rhs(s: Sequence[float], a: float, omega: float) -> tuple[float, float, float, float]:
    r"""Right-hand side of the unicycle model, eq. (3) with the misprint fixed.

    .. math:: \dot x = v\cos\theta,\quad \dot y = v\sin\theta,\quad
              \dot\theta = \omega,\quad \dot v = a

    Parameters
    ----------
    s : sequence of float
        One robot's state ``(x, y, θ, v)``.
    a, omega : float
        Its inputs, held constant over the step.

    Returns
    -------
    tuple of float
        ``ṡ``. :meth:`Plant.step` inlines this (tests/test_plant.py checks it against
        the textbook RK4 built from this function, bit for bit).
    """
    _, _, theta, v = s
    return v * math.cos(theta), v * math.sin(theta), omega, a


class Plant:
    """N unicycles integrated together with RK4 under zero-order hold.

    Parameters
    ----------
    initial : ndarray, shape (N, 4)
        Initial states ``(x, y, θ, v)``, one row per robot.
    limits : Limits
        Physical limits, enforced by :meth:`step`.
    dt : float
        Step, s.
    """

    def __init__(self, initial: np.ndarray, limits: Limits, dt: float) -> None:
        state = np.array(initial, dtype=np.float64)
        if state.ndim != 2 or state.shape[1] != 4:
            raise ValueError(f"initial states must have shape (N, 4), got {state.shape}")
        if not np.all(np.isfinite(state)):
            raise ValueError("initial states must be finite")
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        state[:, 2] = wrap_angle(state[:, 2])
        self._state = state
        self._limits = limits
        self._dt = float(dt)
        n = state.shape[0]
        self._sat = np.zeros((n, 3), dtype=np.int64)

    @property
    def state(self) -> np.ndarray:
        """A copy of the current states, shape (N, 4)."""
        return self._state.copy()

    @property
    def limits(self) -> Limits:
        """The enforced limits."""
        return self._limits

    def saturations(self, index: int) -> SaturationCounts:
        """Saturation counts of robot ``index``."""
        acc, om, sp = (int(c) for c in self._sat[index])
        return SaturationCounts(accel=acc, omega=om, speed=sp)

    def step(self, a: Sequence[float], omega: Sequence[float]) -> tuple[list[float], list[float]]:
        """Advance every robot by one step ``dt``.

        The inputs are saturated, held constant over the step (zero-order hold) and
        integrated with the classical RK4 scheme. Afterwards ``|v|`` is clipped to the
        speed limit and θ is wrapped to (−π, π].

        Parameters
        ----------
        a, omega : sequence of float, length N
            Requested inputs. They must be finite; the caller validates commands.

        Returns
        -------
        tuple of list of float
            The applied (saturated) ``a`` and ``ω``.
        """
        lim = self._limits
        amax, wmax, vmax = lim.accel, lim.omega, lim.speed
        h = self._dt
        half = 0.5 * h
        sixth = h / 6.0
        sat = self._sat
        a_out: list[float] = []
        w_out: list[float] = []
        rows: list[tuple[float, float, float, float]] = []
        # One robot at a time in floats: on (N, 4) arrays numpy's per-call overhead made
        # the step 5 to 7 times slower for 3 robots and about 1.3 times for 10; with 32
        # the arrays were twice as fast, a small part of a tick (docs/performance.md).
        for i, (x, y, th, v) in enumerate(self._state.tolist()):
            ai = float(a[i])
            wi = float(omega[i])
            a_sat = min(max(ai, -amax), amax)
            w_sat = min(max(wi, -wmax), wmax)
            if a_sat != ai:
                sat[i, 0] += 1
            if w_sat != wi:
                sat[i, 1] += 1
            # RK4 on eq. (3) (unicycle_rhs). θ̇ = ω and v̇ = a are constant over the step,
            # so stage j sees θ + c_j ω and v + c_j a with c = (0, h/2, h/2, h), and
            # stages 2 and 3 coincide. Each operation is the textbook scheme's, in its
            # order: the result is bit for bit the stage-by-stage one.
            k1x = v * math.cos(th)
            k1y = v * math.sin(th)
            th2 = th + half * w_sat
            v2 = v + half * a_sat
            k2x = v2 * math.cos(th2)
            k2y = v2 * math.sin(th2)
            th4 = th + h * w_sat
            v4 = v + h * a_sat
            k4x = v4 * math.cos(th4)
            k4y = v4 * math.sin(th4)
            v_new = v + sixth * (a_sat + 2.0 * a_sat + 2.0 * a_sat + a_sat)
            v_clip = min(max(v_new, -vmax), vmax)
            if v_clip != v_new:
                sat[i, 2] += 1
            rows.append(
                (
                    x + sixth * (k1x + 2.0 * k2x + 2.0 * k2x + k4x),
                    y + sixth * (k1y + 2.0 * k2y + 2.0 * k2y + k4y),
                    wrap_scalar(th + sixth * (w_sat + 2.0 * w_sat + 2.0 * w_sat + w_sat)),
                    v_clip,
                )
            )
            a_out.append(a_sat)
            w_out.append(w_sat)
        self._state = np.array(rows)
        return a_out, w_out
