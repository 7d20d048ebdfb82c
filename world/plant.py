"""Unicycle plant: dynamics, RK4 under zero-order hold, and the physical limits.

The plant owns the limits (theory.md §1): it saturates ``|a|`` and ``|ω|`` before
each step, clips ``|v|`` after it, and counts every saturation per robot. Agents do
not clamp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Limits", "Plant", "SaturationCounts", "unicycle_rhs", "wrap_angle"]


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
    return np.pi - np.remainder(np.pi - theta, 2.0 * np.pi)


def unicycle_rhs(
    s: np.ndarray, a: np.ndarray, omega: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    r"""Right-hand side of the unicycle model, eq. (3) with the misprint fixed.

    .. math:: \dot x = v\cos\theta,\quad \dot y = v\sin\theta,\quad
              \dot\theta = \omega,\quad \dot v = a

    Parameters
    ----------
    s : ndarray, shape (N, 4)
        States ``(x, y, θ, v)`` of N robots.
    a, omega : ndarray, shape (N,)
        Inputs, held constant over the step.
    out : ndarray, shape (N, 4), optional
        Where to write ``ṡ`` (a new array if None).

    Returns
    -------
    ndarray, shape (N, 4)
        ``ṡ``.
    """
    theta = s[:, 2]
    v = s[:, 3]
    # Column by column into one array: the same products as stacking four columns, without
    # the temporaries (this runs four times per tick; docs/performance.md).
    if out is None:
        out = np.empty_like(s)
    np.multiply(v, np.cos(theta), out=out[:, 0])
    np.multiply(v, np.sin(theta), out=out[:, 1])
    out[:, 2] = omega
    out[:, 3] = a
    return out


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
        self._k = np.empty((4, n, 4))  # the RK4 stages, reused every step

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

    def saturate(self, a: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clip requested inputs to the limits and count which robots were clipped."""
        lim = self._limits
        # minimum(maximum(·)) is what clip computes, without np.clip's Python wrapper.
        a_sat = np.minimum(np.maximum(a, -lim.accel), lim.accel)
        w_sat = np.minimum(np.maximum(omega, -lim.omega), lim.omega)
        self._sat[:, 0] += a_sat != a
        self._sat[:, 1] += w_sat != omega
        return a_sat, w_sat

    def step(self, a: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every robot by one step ``dt``.

        The inputs are saturated, held constant over the step (zero-order hold) and
        integrated with the classical RK4 scheme. Afterwards ``|v|`` is clipped to the
        speed limit and θ is wrapped to (−π, π].

        Parameters
        ----------
        a, omega : ndarray, shape (N,)
            Requested inputs. They must be finite; the caller validates commands.

        Returns
        -------
        tuple of ndarray
            The applied (saturated) ``a`` and ``ω``.
        """
        a_sat, w_sat = self.saturate(
            np.asarray(a, dtype=np.float64), np.asarray(omega, dtype=np.float64)
        )
        s = self._state
        h = self._dt
        k1 = unicycle_rhs(s, a_sat, w_sat, self._k[0])
        k2 = unicycle_rhs(s + (0.5 * h) * k1, a_sat, w_sat, self._k[1])
        k3 = unicycle_rhs(s + (0.5 * h) * k2, a_sat, w_sat, self._k[2])
        k4 = unicycle_rhs(s + h * k3, a_sat, w_sat, self._k[3])
        new = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        vmax = self._limits.speed
        v = new[:, 3]
        clipped = np.minimum(np.maximum(v, -vmax), vmax)
        self._sat[:, 2] += clipped != v
        new[:, 3] = clipped
        new[:, 2] = wrap_angle(new[:, 2])
        self._state = new
        return a_sat, w_sat
