"""Desired follower offsets ``d(t)`` (Assumption 1; theory.md §4).

Follower ``i`` regulates ``p^i − p^{i−1} − d(t)`` to zero. Assumption 1 of the paper
allows ``d`` to be constant or the output of a stable exosystem. Every offset here is a
frozen dataclass with ``sample(t) -> (d, ḋ, d̈)``, each an ``(x, y)`` tuple of Python
floats, with analytic derivatives. ``ḋ`` enters the error dynamics as
``φ = [−ḋ_x, −ḋ_y, 0, 0]``; the optional feed-forward of theory.md §4 also uses ``ḋ`` and
``d̈``.

Invalid parameters raise :class:`~platoon.protocol.errors.ScenarioError` (bad value) or
:class:`~platoon.protocol.errors.PlatoonDimensionError` (bad shape); both subclass
:class:`ValueError`. A scenario's ``offset`` table is validated by the schema alone;
:func:`make_offset` maps its model to a class (and raises ``TypeError`` for anything else).

References
----------
.. [1] "Stability, Trajectory Following and Formation Control of Wheel Mobile Robot",
   ``paper/wmr-formation-lmi.md``; Assumption 1 and §5.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from platoon.agents.references import Sample, Vec2, _as_positive, _as_vec2
from platoon.protocol.scenario import ConstantOffset, ExponentialOffset
from platoon.protocol.scenario import Offset as OffsetSpec

__all__ = ["Constant", "Exponential", "Offset", "make_offset"]


@runtime_checkable
class Offset(Protocol):
    """A desired inter-robot offset ``d(t)`` with analytic first and second derivatives."""

    def sample(self, t: float) -> Sample:
        """Evaluate the offset at time ``t``.

        Parameters
        ----------
        t : float
            Time in seconds, ``t >= 0``.

        Returns
        -------
        d, d_dot, d_ddot : tuple of float
            Offset and its first two time derivatives, each an ``(x, y)`` tuple.
        """
        ...

    def jerk_bound(self, t0: float, t1: float) -> float:
        """An upper bound on ``‖d³d/dt³‖`` over ``[t0, t1]`` (the verdict's sampled-data
        allowance for a follower that feeds ``d̈`` forward)."""
        ...


@dataclass(frozen=True, slots=True)
class Constant:
    """A constant offset: ``d(t) = d₀``, ``ḋ = d̈ = 0``.

    Parameters
    ----------
    value : tuple of float
        The offset ``d₀ = (d_x, d_y)`` in metres.
    """

    value: Vec2

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _as_vec2(self.value, "Constant.value"))

    def sample(self, t: float) -> Sample:
        """Evaluate ``(d, ḋ, d̈)`` at time ``t``.

        Parameters
        ----------
        t : float
            Time in seconds (unused).

        Returns
        -------
        d, d_dot, d_ddot : tuple of float
            ``(value, (0, 0), (0, 0))``.
        """
        return self.value, (0.0, 0.0), (0.0, 0.0)

    def jerk_bound(self, t0: float, t1: float) -> float:
        """0: a constant offset does not move."""
        return 0.0


@dataclass(frozen=True, slots=True)
class Exponential:
    """An offset that moves exponentially from one value to another.

    It is the output of the stable exosystem ``ḋ = −λ (d − d_to)``, ``d(0) = d_from``:

    .. math::

        d(t) = d_{to} + (d_{from} - d_{to})\\, e^{-\\lambda t}, \\qquad
        \\dot d(t) = -\\lambda\\, (d(t) - d_{to}), \\qquad
        \\ddot d(t) = \\lambda^2\\, (d(t) - d_{to}).

    Parameters
    ----------
    from_ : tuple of float
        Offset ``d_from`` at ``t = 0``, in metres.
    to : tuple of float
        Limit ``d_to`` as ``t → ∞``, in metres.
    rate : float
        Rate ``λ > 0`` in 1/s (the time constant is ``1/λ``).

    Notes
    -----
    Intended for ``t >= 0``: for large negative ``t`` the exponential overflows.

    Examples
    --------
    The offset of the paper's §5.1, ``d(t) = [1 − 2(1 − e^{−t}), −1]``:

    >>> d = Exponential(from_=(1.0, -1.0), to=(-1.0, -1.0), rate=1.0)
    >>> d.sample(0.0)
    ((1.0, -1.0), (-2.0, -0.0), (2.0, 0.0))
    """

    from_: Vec2
    to: Vec2
    rate: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "from_", _as_vec2(self.from_, "Exponential.from_"))
        object.__setattr__(self, "to", _as_vec2(self.to, "Exponential.to"))
        object.__setattr__(self, "rate", _as_positive(self.rate, "Exponential.rate"))

    def sample(self, t: float) -> Sample:
        """Evaluate ``(d, ḋ, d̈)`` at time ``t``; see the class docstring for the maths.

        Parameters
        ----------
        t : float
            Time in seconds.

        Returns
        -------
        d, d_dot, d_ddot : tuple of float
            Offset and its first two time derivatives, each an ``(x, y)`` tuple.
        """
        lam = self.rate
        g = math.exp(-lam * t)
        fx, fy = self.from_
        tx, ty = self.to
        h = 1.0 - g
        ex = (fx - tx) * g  # d − d_to
        ey = (fy - ty) * g
        lam2 = lam * lam
        # g·d_from + (1 − g)·d_to equals d_from exactly at t = 0 and d_to once g underflows.
        d = (g * fx + h * tx, g * fy + h * ty)
        return d, (-lam * ex, -lam * ey), (lam2 * ex, lam2 * ey)

    def jerk_bound(self, t0: float, t1: float) -> float:
        """``λ³‖d_from − d_to‖e^{−λ·max(t0, 0)}``: the jerk ``−λ³(d − d_to)`` shrinks in norm."""
        fx, fy = self.from_
        tx, ty = self.to
        return self.rate**3 * math.hypot(fx - tx, fy - ty) * math.exp(-self.rate * max(t0, 0.0))


def make_offset(spec: OffsetSpec) -> Offset:
    """Build the offset of a follower's validated ``offset`` table.

    The table was validated by the scenario schema (:mod:`platoon.protocol.scenario`),
    which is the only validation of it: ``constant`` → :class:`Constant`,
    ``exponential`` → :class:`Exponential`.

    Parameters
    ----------
    spec : ConstantOffset or ExponentialOffset
        The table, as the schema's model.

    Returns
    -------
    Offset

    Raises
    ------
    TypeError
        ``spec`` is not an offset model.
    """
    if isinstance(spec, ConstantOffset):
        return Constant(value=spec.value)
    if isinstance(spec, ExponentialOffset):
        return Exponential(from_=spec.from_, to=spec.to, rate=spec.rate)
    raise TypeError(f"not an offset spec: {type(spec).__name__}")
