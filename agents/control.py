r"""Control laws of the leader (eq. 9) and the followers (eq. 22, Remark 1).

Both laws compute a Cartesian acceleration ``u`` and map it to the unicycle inputs
``(a, ω)`` with :func:`cartesian_to_unicycle` (theory.md §2). They are evaluated with
plain Python floats: the matrices are 2×4 and 4×4, and numpy's per-call overhead on
such sizes costs more than the arithmetic (issue "Performance"). The arithmetic is
fixed, so a law gives bit-identical commands wherever it runs.

Sign convention: ``u = +K e`` (python-control's ``lqr`` returns gains for ``u = −K x``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from platoon.protocol.errors import PlatoonDimensionError
from platoon.protocol.messages import Command, Measurement

__all__ = [
    "FollowerLaw",
    "LeaderLaw",
    "Trajectory",
    "cartesian_to_unicycle",
    "effective_speed",
]

Vec2 = tuple[float, float]


class Trajectory(Protocol):
    """Anything with analytic samples ``(p, ṗ, p̈)``: a reference or an offset."""

    def sample(self, t: float) -> tuple[Vec2, Vec2, Vec2]:
        """Value, first and second derivative at time ``t``."""
        ...


def effective_speed(v: float, v_min: float) -> float:
    r"""Low-speed regularisation of the speed in the (a, ω) map (theory.md §2).

    .. math:: v_\text{eff} = \operatorname{sign}(v)\,\max(|v|, v_\text{min}),
              \qquad \operatorname{sign}(0) = +1
    """
    mag = max(abs(v), v_min)
    return mag if v >= 0.0 else -mag


def cartesian_to_unicycle(
    u1: float, u2: float, theta: float, v: float, v_min: float
) -> tuple[float, float]:
    r"""Invert ``u = M(θ, v)·[a, ω]ᵀ`` (theory.md §2).

    .. math::
        a = \cos\theta\,u_1 + \sin\theta\,u_2, \qquad
        \omega = \frac{-\sin\theta\,u_1 + \cos\theta\,u_2}{v_\text{eff}}

    ``det M = v``, so the exact inverse is singular at ``v = 0``; dividing by
    :func:`effective_speed` keeps ``ω`` finite. For ``|v| ≥ v_min`` the map is exact.
    The world's limits on ``(a, ω)`` still apply afterwards.

    Parameters
    ----------
    u1, u2 : float
        Cartesian acceleration requested.
    theta, v : float
        The robot's own heading and speed.
    v_min : float
        Regularisation speed, > 0.

    Returns
    -------
    tuple of float
        ``(a, ω)``.
    """
    c = math.cos(theta)
    s = math.sin(theta)
    return c * u1 + s * u2, (-s * u1 + c * u2) / effective_speed(v, v_min)


def _gain_rows(
    K: Sequence[Sequence[float]] | np.ndarray, name: str
) -> tuple[tuple[float, ...], ...]:
    arr = np.asarray(K, dtype=np.float64)
    if arr.shape != (2, 4):
        raise PlatoonDimensionError(f"{name} must be 2x4, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PlatoonDimensionError(f"{name} must be finite")
    return tuple(tuple(float(x) for x in row) for row in arr)


def _matvec(M: tuple[tuple[float, ...], ...], e: Sequence[float]) -> tuple[float, ...]:
    return tuple(m0 * e[0] + m1 * e[1] + m2 * e[2] + m3 * e[3] for m0, m1, m2, m3 in M)


class LeaderLaw:
    r"""Trajectory tracking law (9): ``u = K ẽ + a_r``.

    With the measured error (theory.md §3)

    .. math:: \tilde e = [x - x_r,\; y - y_r,\; v\cos\theta - \dot x_r,\; v\sin\theta - \dot y_r]
              + \delta

    where the measurement's ``pos`` and ``vel`` are the leader's absolute position and
    Cartesian velocity.

    Parameters
    ----------
    K : array_like, shape (2, 4)
        Feedback gain.
    reference : Trajectory
        The reference ``(p_r, ṗ_r, p̈_r)``.
    dt : float
        Tick length; the law evaluates the reference at ``t = k·dt``.
    v_min : float
        Low-speed regularisation of the (a, ω) map.
    """

    def __init__(
        self,
        K: Sequence[Sequence[float]] | np.ndarray,
        reference: Trajectory,
        dt: float,
        v_min: float,
    ) -> None:
        self.K = _gain_rows(K, "K")
        self.reference = reference
        self.dt = float(dt)
        self.v_min = float(v_min)

    def error(self, meas: Measurement) -> tuple[float, float, float, float]:
        """Measured tracking error ``ẽ`` at the measurement's tick."""
        (px, py), (vx, vy), _ = self.reference.sample(meas.k * self.dt)
        return (meas.pos[0] - px, meas.pos[1] - py, meas.vel[0] - vx, meas.vel[1] - vy)

    def step(self, meas: Measurement) -> Command:
        """The command answering ``meas``."""
        (px, py), (vx, vy), (ax, ay) = self.reference.sample(meas.k * self.dt)
        e = (meas.pos[0] - px, meas.pos[1] - py, meas.vel[0] - vx, meas.vel[1] - vy)
        f1, f2 = _matvec(self.K, e)
        u1 = f1 + ax
        u2 = f2 + ay
        a, w = cartesian_to_unicycle(u1, u2, meas.theta, meas.v, self.v_min)
        return Command(k=meas.k, robot=meas.robot, a=a, omega=w, u=(u1, u2), u_fb=(f1, f2))


class FollowerLaw:
    r"""Leader–follower law (22) with the continuous boundary layer of Remark 1.

    .. math::
        u = K\tilde e - \sigma\,\frac{B^\top P \tilde e}{\max(\|B^\top P\tilde e\|, \rho)}

    i.e. ``−σ·BᵀPẽ/‖BᵀPẽ‖`` outside the layer and ``−σ·BᵀPẽ/ρ`` inside it
    (theory.md §4 fixes the paper's misprinted ``K e + ρ``). ``σ = 0`` turns the robust
    term off. The error, from the measured relative position and velocity, is

    .. math:: \tilde e = [x^i - x^{i-1} - d_x,\; y^i - y^{i-1} - d_y,\;
              \dot x^i - \dot x^{i-1},\; \dot y^i - \dot y^{i-1}] + \delta

    With ``feedforward`` on, ``ḋ`` is subtracted from the velocity error and ``d̈`` is
    added to ``u``, which removes the offset term ``φ(t)`` of eq. (21) exactly.

    With ``lead_feedforward`` on (the string-stable law, theory-notes §14), the
    predecessor's own command ``u^{i−1}`` of the same tick (:attr:`lead`, of tick
    :attr:`lead_k`, set by the controller before each :meth:`step`) is added to ``u``, and
    the command names that tick (``Command.lead_k``): the error
    dynamics then see ``s^{i−1} − u^{i−1}``, the predecessor's acceleration *not* announced
    in its command, instead of ``s^{i−1}`` itself.

    Parameters
    ----------
    K : array_like, shape (2, 4)
        Feedback gain.
    P : array_like, shape (4, 4)
        Lyapunov matrix ``P = R⁻¹`` of the design.
    sigma : float
        Assumed bound on the predecessor's acceleration (Assumption 2), ≥ 0.
    rho : float
        Boundary-layer width, > 0.
    offset : Trajectory
        Desired offset ``d(t)`` from the predecessor.
    dt : float
        Tick length.
    v_min : float
        Low-speed regularisation of the (a, ω) map.
    feedforward : bool
        Feed the offset's derivatives forward.
    lead_feedforward : bool
        Feed the predecessor's command ``u^{i−1}`` forward.
    """

    def __init__(
        self,
        K: Sequence[Sequence[float]] | np.ndarray,
        P: Sequence[Sequence[float]] | np.ndarray,
        sigma: float,
        rho: float,
        offset: Trajectory,
        dt: float,
        v_min: float,
        feedforward: bool = False,
        lead_feedforward: bool = False,
    ) -> None:
        self.K = _gain_rows(K, "K")
        P_arr = np.asarray(P, dtype=np.float64)
        if P_arr.shape != (4, 4):
            raise PlatoonDimensionError(f"P must be 4x4, got shape {P_arr.shape}")
        # B^T P is the velocity rows of P (B selects the last two states).
        self.BtP = _gain_rows(P_arr[2:4, :], "B^T P")
        if sigma < 0.0 or rho <= 0.0:
            raise ValueError(f"need sigma >= 0 and rho > 0, got sigma={sigma}, rho={rho}")
        self.sigma = float(sigma)
        self.rho = float(rho)
        self.offset = offset
        self.dt = float(dt)
        self.v_min = float(v_min)
        self.feedforward = bool(feedforward)
        self.lead_feedforward = bool(lead_feedforward)
        #: The predecessor's Cartesian ``u`` to feed forward (zero until it has sent one)
        #: and the tick it answered (−1: none yet); its controller sets both before each
        #: :meth:`step`.
        self.lead: tuple[float, float] = (0.0, 0.0)
        self.lead_k = -1

    def error(self, meas: Measurement) -> tuple[float, float, float, float]:
        """Measured formation error ``ẽ`` at the measurement's tick."""
        (dx, dy), (ddx, ddy), _ = self.offset.sample(meas.k * self.dt)
        if not self.feedforward:
            ddx = ddy = 0.0
        return (meas.pos[0] - dx, meas.pos[1] - dy, meas.vel[0] - ddx, meas.vel[1] - ddy)

    def step(self, meas: Measurement) -> Command:
        """The command answering ``meas``."""
        (dx, dy), (ddx, ddy), (dddx, dddy) = self.offset.sample(meas.k * self.dt)
        if not self.feedforward:
            ddx = ddy = dddx = dddy = 0.0
        e = (meas.pos[0] - dx, meas.pos[1] - dy, meas.vel[0] - ddx, meas.vel[1] - ddy)
        f1, f2 = _matvec(self.K, e)
        u1 = f1 + dddx
        u2 = f2 + dddy
        lead_k = -1
        if self.lead_feedforward:
            u1 += self.lead[0]
            u2 += self.lead[1]
            lead_k = self.lead_k
        if self.sigma > 0.0:
            w1, w2 = _matvec(self.BtP, e)
            scale = self.sigma / max(math.hypot(w1, w2), self.rho)
            u1 -= scale * w1
            u2 -= scale * w2
        a, w = cartesian_to_unicycle(u1, u2, meas.theta, meas.v, self.v_min)
        return Command(
            k=meas.k, robot=meas.robot, a=a, omega=w, u=(u1, u2), u_fb=(f1, f2), lead_k=lead_k
        )
