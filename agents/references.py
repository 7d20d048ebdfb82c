"""Reference trajectories for the platoon leader (theory.md §3, §5).

Every reference is a frozen dataclass with one method, ``sample(t)``, that returns
the reference position, velocity and acceleration

.. math:: (p_r(t),\\ \\dot p_r(t),\\ \\ddot p_r(t)), \\qquad p_r(t) \\in \\mathbb{R}^2,

as three ``(x, y)`` tuples of Python floats. The leader's error (theory.md §3) uses
``p_r`` and ``ṗ_r``, and its control law ``u = K e + a_r`` feeds ``a_r = p̈_r`` forward.

All derivatives are analytic: they are the exact derivatives of the position that
``sample`` returns, not finite differences. ``sample`` runs once per control tick, so the
closed-form references evaluate with :mod:`math` on scalars, and :class:`Waypoints`
evaluates a spline whose coefficients are precomputed at construction.

Construction validates every parameter (the classes are usable without a scenario). A wrong
shape raises :class:`~platoon.protocol.errors.PlatoonDimensionError`; a non-finite or
out-of-range value raises :class:`~platoon.protocol.errors.ScenarioError`. Both subclass
:class:`ValueError`, and every message names the offending parameter. A scenario's
``reference`` table is validated by the schema alone; :func:`make_reference` maps its model
to a class (and raises ``TypeError`` for anything else).

References
----------
.. [1] "Stability, Trajectory Following and Formation Control of Wheel Mobile Robot",
   ``paper/wmr-formation-lmi.md``; §4.1 (circle) and §5.2 (ramp).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, TypeAlias, runtime_checkable

import numpy as np

from platoon.protocol.errors import PlatoonDimensionError, ScenarioError
from platoon.protocol.scenario import CircleRef, LemniscateRef, RampRef, WaypointsRef
from platoon.protocol.scenario import Reference as ReferenceSpec

__all__ = [
    "Circle",
    "Lemniscate",
    "Ramp",
    "Reference",
    "Sample",
    "Vec2",
    "Waypoints",
    "make_reference",
]

#: A planar vector ``(x, y)``.
Vec2: TypeAlias = tuple[float, float]
#: What ``sample(t)`` returns: ``(p, ṗ, p̈)``.
Sample: TypeAlias = tuple[Vec2, Vec2, Vec2]


@runtime_checkable
class Reference(Protocol):
    """A planar reference trajectory with analytic first and second derivatives."""

    def sample(self, t: float) -> Sample:
        """Evaluate the reference at time ``t``.

        Parameters
        ----------
        t : float
            Time in seconds, ``t >= 0``.

        Returns
        -------
        p, p_dot, p_ddot : tuple of float
            Position, velocity and acceleration, each an ``(x, y)`` tuple.
        """
        ...

    def jerk_bound(self, t0: float, t1: float) -> float:
        """An upper bound on ``‖d³p/dt³‖`` over ``[t0, t1]``, so that
        ``‖p̈(t) − p̈(t0)‖ ≤ (t − t0)·jerk_bound(t0, t1)`` there (the verdict's
        sampled-data allowance, docs/theory-notes.md §12)."""
        ...


# ---------------------------------------------------------------------------
# Validation helpers (also used by platoon.agents.offsets)


def _as_real(value: object, name: str) -> float:
    """Return ``value`` as a finite float, or raise an error naming ``name``."""
    if isinstance(value, str | bytes):
        raise ScenarioError(f"{name} must be a real number, got {value!r}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(x):
        raise ScenarioError(f"{name} must be finite, got {x!r}")
    return x


def _as_positive(value: object, name: str) -> float:
    """Return ``value`` as a finite float ``> 0``, or raise an error naming ``name``."""
    x = _as_real(value, name)
    if x <= 0.0:
        raise ScenarioError(f"{name} must be > 0, got {x!r}")
    return x


def _as_vec2(value: object, name: str) -> Vec2:
    """Return ``value`` as a finite ``(x, y)`` float tuple, or raise naming ``name``."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise PlatoonDimensionError(f"{name} must be a pair (x, y), got {value!r}")
    if len(value) != 2:
        raise PlatoonDimensionError(
            f"{name} must have 2 components (x, y), got {len(value)}: {value!r}"
        )
    return (_as_real(value[0], f"{name}[0]"), _as_real(value[1], f"{name}[1]"))


def _as_points(value: object, name: str) -> tuple[Vec2, ...]:
    """Return ``value`` as a tuple of finite ``(x, y)`` tuples, or raise naming ``name``."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise PlatoonDimensionError(f"{name} must be a sequence of (x, y) pairs, got {value!r}")
    return tuple(_as_vec2(q, f"{name}[{k}]") for k, q in enumerate(value))


# ---------------------------------------------------------------------------
# Closed-form references


@dataclass(frozen=True, slots=True)
class Circle:
    """Uniform motion on a circle.

    .. math::

        p(t) = c + r\\,(\\cos\\vartheta, \\sin\\vartheta), \\quad
        \\vartheta = \\omega t + \\varphi,

        \\dot p(t) = r\\omega\\,(-\\sin\\vartheta, \\cos\\vartheta), \\quad
        \\ddot p(t) = -\\omega^2 (p(t) - c).

    The speed is ``|ω|·r``; ``ω > 0`` runs counter-clockwise.

    Parameters
    ----------
    center : tuple of float
        Centre ``c = (cx, cy)`` in metres. Any length-2 sequence is accepted and stored
        as a float tuple.
    radius : float
        Radius ``r > 0`` in metres.
    omega : float
        Angular rate ``ω`` in rad/s (any sign; ``0`` is a fixed point).
    phase : float
        Phase ``φ`` in rad at ``t = 0``.

    Examples
    --------
    The circle of the paper's §4.1, ``(2 cos 0.025t, 2 sin 0.025t)``:

    >>> p, p_dot, p_ddot = Circle((0.0, 0.0), radius=2.0, omega=0.025, phase=0.0).sample(0.0)
    >>> p, p_dot
    ((2.0, 0.0), (-0.0, 0.05))
    """

    center: Vec2
    radius: float
    omega: float
    phase: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _as_vec2(self.center, "Circle.center"))
        object.__setattr__(self, "radius", _as_positive(self.radius, "Circle.radius"))
        object.__setattr__(self, "omega", _as_real(self.omega, "Circle.omega"))
        object.__setattr__(self, "phase", _as_real(self.phase, "Circle.phase"))

    def sample(self, t: float) -> Sample:
        """Evaluate ``(p, ṗ, p̈)`` at time ``t``; see the class docstring for the maths.

        Parameters
        ----------
        t : float
            Time in seconds.

        Returns
        -------
        p, p_dot, p_ddot : tuple of float
            Position, velocity and acceleration, each an ``(x, y)`` tuple.
        """
        w = self.omega
        th = w * t + self.phase
        rc = self.radius * math.cos(th)
        rs = self.radius * math.sin(th)
        cx, cy = self.center
        w2 = w * w
        return (cx + rc, cy + rs), (-w * rs, w * rc), (-w2 * rc, -w2 * rs)

    def jerk_bound(self, t0: float, t1: float) -> float:
        """``r|ω|³``: the jerk's norm is constant on a circle."""
        return self.radius * abs(self.omega) ** 3


@dataclass(frozen=True, slots=True)
class Ramp:
    """Straight line at constant velocity.

    .. math:: p(t) = p_0 + v\\,t, \\qquad \\dot p(t) = v, \\qquad \\ddot p(t) = 0.

    Parameters
    ----------
    start : tuple of float
        Position ``p_0`` at ``t = 0`` in metres.
    velocity : tuple of float
        Constant velocity ``v`` in m/s.

    Examples
    --------
    The ramp of the paper's §5.2, ``x = y = 0.4 t``:

    >>> Ramp(start=(0.0, 0.0), velocity=(0.4, 0.4)).sample(10.0)
    ((4.0, 4.0), (0.4, 0.4), (0.0, 0.0))
    """

    start: Vec2
    velocity: Vec2

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _as_vec2(self.start, "Ramp.start"))
        object.__setattr__(self, "velocity", _as_vec2(self.velocity, "Ramp.velocity"))

    def sample(self, t: float) -> Sample:
        """Evaluate ``(p, ṗ, p̈)`` at time ``t``; see the class docstring for the maths.

        Parameters
        ----------
        t : float
            Time in seconds.

        Returns
        -------
        p, p_dot, p_ddot : tuple of float
            Position, velocity and acceleration, each an ``(x, y)`` tuple.
        """
        x0, y0 = self.start
        vx, vy = self.velocity
        return (x0 + vx * t, y0 + vy * t), (vx, vy), (0.0, 0.0)

    def jerk_bound(self, t0: float, t1: float) -> float:
        """0: a ramp has no acceleration."""
        return 0.0


@dataclass(frozen=True, slots=True)
class Lemniscate:
    """Figure-eight: the lemniscate of Gerono, traversed with uniform parameter rate.

    .. math::

        p(t) = c + a\\,\\bigl(\\sin\\vartheta,\\ \\tfrac12 \\sin 2\\vartheta\\bigr), \\quad
        \\vartheta = \\omega t + \\varphi,

        \\dot p(t) = a\\omega\\,(\\cos\\vartheta,\\ \\cos 2\\vartheta), \\quad
        \\ddot p(t) = -a\\omega^2\\,(\\sin\\vartheta,\\ 2 \\sin 2\\vartheta).

    The curve satisfies Gerono's equation :math:`X^4 = a^2 (X^2 - Y^2)` with
    :math:`(X, Y) = p - c`. It spans ``|X| <= a`` and ``|Y| <= a/2``, and it crosses
    itself at ``c``, which it passes at ``ϑ = 0`` and ``ϑ = π`` heading along
    ``(±1, 1)/√2``. The period is ``2π/|ω|``. The speed
    ``|ṗ| = a|ω|·(cos²ϑ + cos²2ϑ)^{1/2}`` is not constant: it is ``a|ω|·√2`` at the
    crossing, ``a|ω|`` at the lobe tips and at least ``a|ω|·√7/4`` everywhere.

    Parameters
    ----------
    center : tuple of float
        Crossing point ``c`` in metres.
    size : float
        Half-width ``a > 0`` in metres (the half-height is ``a/2``).
    omega : float
        Parameter rate ``ω`` in rad/s.
    phase : float, optional
        Parameter ``φ`` at ``t = 0`` in rad; default 0 (start at the crossing).
    """

    center: Vec2
    size: float
    omega: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _as_vec2(self.center, "Lemniscate.center"))
        object.__setattr__(self, "size", _as_positive(self.size, "Lemniscate.size"))
        object.__setattr__(self, "omega", _as_real(self.omega, "Lemniscate.omega"))
        object.__setattr__(self, "phase", _as_real(self.phase, "Lemniscate.phase"))

    def sample(self, t: float) -> Sample:
        """Evaluate ``(p, ṗ, p̈)`` at time ``t``; see the class docstring for the maths.

        Parameters
        ----------
        t : float
            Time in seconds.

        Returns
        -------
        p, p_dot, p_ddot : tuple of float
            Position, velocity and acceleration, each an ``(x, y)`` tuple.
        """
        a = self.size
        w = self.omega
        th = w * t + self.phase
        s1 = math.sin(th)
        c1 = math.cos(th)
        s2 = 2.0 * s1 * c1  # sin 2ϑ
        c2 = c1 * c1 - s1 * s1  # cos 2ϑ
        cx, cy = self.center
        aw = a * w
        aw2 = aw * w
        return (
            (cx + a * s1, cy + 0.5 * a * s2),
            (aw * c1, aw * c2),
            (-aw2 * s1, -2.0 * aw2 * s2),
        )

    def jerk_bound(self, t0: float, t1: float) -> float:
        """``a|ω|³·√17``: ``d³p/dt³ = −aω³(cos ϑ, 4 cos 2ϑ)``, whose norm is at most that."""
        return self.size * abs(self.omega) ** 3 * math.sqrt(17.0)


# ---------------------------------------------------------------------------
# Waypoints


@dataclass(frozen=True, slots=True)
class Waypoints:
    """A C² path through waypoints, traversed at approximately constant speed.

    The path is a natural cubic spline :math:`\\gamma(s)` of ``x`` and ``y`` against the
    cumulative chord length

    .. math:: s_0 = 0, \\qquad s_k = s_{k-1} + \\lVert q_k - q_{k-1} \\rVert,

    so :math:`\\gamma(s_k) = q_k` and it is C² on ``[0, L]``, ``L = s_{n-1}``. It is
    re-timed by ``s = V t``:

    .. math::

        p(t) = \\gamma(Vt), \\qquad \\dot p(t) = V \\gamma'(Vt), \\qquad
        \\ddot p(t) = V^2 \\gamma''(Vt).

    Waypoint ``q_k`` is therefore reached at ``t_k = s_k / V`` (:attr:`knot_times`),
    and the last one at :attr:`duration` ``= L / V``.

    **Speed.** Chord length only approximates arc length, so ``|γ'(s)|`` is close to 1
    but not equal to it: the speed ``|ṗ| = V |γ'|`` is only approximately ``V``. It
    deviates most where the path turns sharply between widely spaced points; it is
    exactly ``V`` when the waypoints are collinear, and within about 1.5 % of ``V`` for
    17 equally spaced points on a closed circle. ``ṗ`` and ``p̈`` are always the exact
    derivatives of the ``p`` returned.

    **Outside [0, L].** For ``t > L/V`` the reference continues along the end tangent
    with the end velocity and zero acceleration,
    ``p(t) = q_{n-1} + V γ'(L) (t − L/V)``; for ``t < 0`` it extends backwards along the
    start tangent in the same way. A natural spline has ``γ'' = 0`` at both ends, so the
    extended reference is still C² and is finite for every finite ``t``.

    Parameters
    ----------
    points : sequence of (float, float)
        At least two waypoints ``q_k`` in metres; consecutive points must differ.
        Stored as a tuple of float tuples.
    speed : float
        Path speed ``V > 0`` in m/s (chord length per second).
    """

    points: tuple[Vec2, ...]
    speed: float
    # Derived at construction: knots s_k, and per segment the cubic coefficients
    # (x3, x2, x1, x0, y3, y2, y1, y0) in powers of (s - s_k).
    _knots: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _coefs: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)
    _end_tangent: Vec2 = field(init=False, repr=False, compare=False)
    _start_tangent: Vec2 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pts = _as_points(self.points, "Waypoints.points")
        if len(pts) < 2:
            raise ScenarioError(f"Waypoints.points needs at least 2 points, got {len(pts)}")
        speed = _as_positive(self.speed, "Waypoints.speed")

        knots = [0.0]
        for k in range(1, len(pts)):
            chord = math.hypot(pts[k][0] - pts[k - 1][0], pts[k][1] - pts[k - 1][1])
            if chord == 0.0:
                raise ScenarioError(
                    f"Waypoints.points[{k - 1}] and [{k}] coincide at {pts[k]}; "
                    "consecutive waypoints must differ"
                )
            knots.append(knots[-1] + chord)

        # Imported here: SciPy's interpolate costs about 0.8 s to import, and only
        # waypoint references need it (every tool that reads a scenario imports this module).
        from scipy.interpolate import CubicSpline

        spline = CubicSpline(np.array(knots), np.array(pts), axis=0, bc_type="natural")
        c = spline.c  # shape (4, n - 1, 2), highest power first
        coefs = tuple(
            tuple(float(v) for v in (*c[:, i, 0], *c[:, i, 1])) for i in range(len(pts) - 1)
        )
        # Tangents γ'(0) and γ'(L), from the first and last cubic pieces.
        x3, x2, x1, _, y3, y2, y1, _ = coefs[-1]
        h = knots[-1] - knots[-2]
        end_tangent = (
            (3.0 * x3 * h + 2.0 * x2) * h + x1,
            (3.0 * y3 * h + 2.0 * y2) * h + y1,
        )
        start_tangent = (coefs[0][2], coefs[0][6])

        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "_knots", tuple(knots))
        object.__setattr__(self, "_coefs", coefs)
        object.__setattr__(self, "_end_tangent", end_tangent)
        object.__setattr__(self, "_start_tangent", start_tangent)

    @property
    def length(self) -> float:
        """Total chord length ``L`` of the polyline through the points, in metres."""
        return self._knots[-1]

    @property
    def duration(self) -> float:
        """Time ``L / V`` at which the last waypoint is reached, in seconds."""
        return self._knots[-1] / self.speed

    @property
    def knot_times(self) -> tuple[float, ...]:
        """Times ``t_k = s_k / V`` at which each waypoint is reached, in seconds."""
        return tuple(s / self.speed for s in self._knots)

    def sample(self, t: float) -> Sample:
        """Evaluate ``(p, ṗ, p̈)`` at time ``t``; see the class docstring for the maths.

        Parameters
        ----------
        t : float
            Time in seconds.

        Returns
        -------
        p, p_dot, p_ddot : tuple of float
            Position, velocity and acceleration, each an ``(x, y)`` tuple.
        """
        speed = self.speed
        s = speed * t
        knots = self._knots
        if s >= knots[-1]:
            (qx, qy), (gx, gy) = self.points[-1], self._end_tangent
            ds = s - knots[-1]
            return (qx + gx * ds, qy + gy * ds), (gx * speed, gy * speed), (0.0, 0.0)
        if s < 0.0:
            (qx, qy), (gx, gy) = self.points[0], self._start_tangent
            return (qx + gx * s, qy + gy * s), (gx * speed, gy * speed), (0.0, 0.0)
        i = bisect_right(knots, s) - 1
        x3, x2, x1, x0, y3, y2, y1, y0 = self._coefs[i]
        ds = s - knots[i]
        v2 = speed * speed
        return (
            (((x3 * ds + x2) * ds + x1) * ds + x0, ((y3 * ds + y2) * ds + y1) * ds + y0),
            (
                ((3.0 * x3 * ds + 2.0 * x2) * ds + x1) * speed,
                ((3.0 * y3 * ds + 2.0 * y2) * ds + y1) * speed,
            ),
            ((6.0 * x3 * ds + 2.0 * x2) * v2, (6.0 * y3 * ds + 2.0 * y2) * v2),
        )

    def jerk_bound(self, t0: float, t1: float) -> float:
        """``6V³·max ‖(x₃, y₃)‖`` over the pieces: the jerk of each cubic piece is constant
        (0 beyond the ends)."""
        return 6.0 * self.speed**3 * max(math.hypot(c[0], c[4]) for c in self._coefs)


# ---------------------------------------------------------------------------
# Factory


def make_reference(spec: ReferenceSpec) -> Reference:
    """Build the reference of a leader's validated ``reference`` table.

    The table was validated by the scenario schema (:mod:`platoon.protocol.scenario`),
    which is the only validation of it; this maps each kind to its class:
    ``circle`` → :class:`Circle`, ``ramp`` → :class:`Ramp`, ``lemniscate`` →
    :class:`Lemniscate`, ``waypoints`` → :class:`Waypoints`.

    Parameters
    ----------
    spec : CircleRef, RampRef, LemniscateRef or WaypointsRef
        The table, as the schema's model.

    Returns
    -------
    Reference

    Raises
    ------
    TypeError
        ``spec`` is not a reference model.
    """
    if isinstance(spec, CircleRef):
        return Circle(center=spec.center, radius=spec.radius, omega=spec.omega, phase=spec.phase)
    if isinstance(spec, RampRef):
        return Ramp(start=spec.start, velocity=spec.velocity)
    if isinstance(spec, LemniscateRef):
        return Lemniscate(center=spec.center, size=spec.size, omega=spec.omega, phase=spec.phase)
    if isinstance(spec, WaypointsRef):
        return Waypoints(points=spec.points, speed=spec.speed)
    raise TypeError(f"not a reference spec: {type(spec).__name__}")
