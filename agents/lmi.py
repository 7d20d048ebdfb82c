r"""LMI design and certification of the tracking gain ``K`` (theory.md §3–§5).

The leader's error (eq. 8) and every follower's error (eq. 21) obey

.. math:: \dot e = A e + B u + w(t), \qquad u = K e,

with the double-integrator pair :data:`A`, :data:`B` of eq. (8) and the disturbance ``w``
(``-B a_r``, which the law cancels, or ``-B s^{i-1} + φ`` for a follower). Sign convention:
**u = +K e** (theory.md §3). Every design returns a :class:`GainResult` with the gain, the
Lyapunov matrix ``P = R^{-1}`` of ``V = eᵀ P e`` (the ``P`` of the follower law (22)) and a
:class:`Certificate`.

Functions
---------
design_decay
    Theorem 1 / 4 (eq. 10, 23): decay rate ``α`` of ``V``.
design_input_bound
    Theorem 2 / 5 (eq. 11, 24–26): decay plus ``‖K e(t)‖ < η`` from the box ``|e_p| ≤ μ₁``,
    ``|e_v| ≤ μ₂``; optionally jointly with the noise LMI.
design_noise
    theory.md §3 "Noisy measurements" (Lemma 1): minimise the steady-state bound.
gain_from_lyapunov
    An explicit ``K`` with ``P`` from ``(A+BK)ᵀP + P(A+BK) = -I``.
verify_gain
    Certify an explicit ``K`` against the same LMIs (``S = K R`` is linear in ``R``).
design_from_spec
    Dispatch on a scenario's design spec.

Numerical method
----------------
The strict LMIs ``X < 0`` are solved as ``X ⪯ -margin·I`` (the paper's ``ε₀``; default
:data:`~platoon.protocol.constants.DEFAULT_LMI_MARGIN`) with cvxpy + Clarabel, in two phases:

1. **Phase I** maximises the common margin ``t`` of all the LMIs. That problem is always
   feasible and bounded, so *infeasibility is read from its optimal value* (``t* < 0``) and
   never from Clarabel's infeasibility detection, which stalls ("InsufficientProgress") on
   these badly scaled LMIs, e.g. for ``η = 0.001, μ₁ = 4``.
2. **Phase II** (when there is an objective) optimises among the certified points:
   ``min ‖S‖₂`` for :func:`design_decay`; ``min κ(R)`` whenever ``b`` is given, by
   bisection on ``κ`` (a generalized-eigenvalue problem) over always-feasible
   maximum-margin problems, because a direct ``min κ`` stalls in Clarabel for the paper's
   tiny gains. If phase II fails, or its point fails the independent check, the phase-I
   point is kept and the certificate's message says so.

Every candidate is then checked **independently of the solver**: the margins
(smallest eigenvalues of the matrices that must be positive definite) are recomputed with
:func:`numpy.linalg.eigvalsh` from the returned ``K`` and ``R`` (with ``S := K R``), and a
candidate counts only if all exceed :data:`~platoon.protocol.constants.LMI_CHECK_TOLERANCE`. This is
also the policy for ``OPTIMAL_INACCURATE``: such a point is used only if it passes the check.

When ``μ₁, μ₂`` are given, the LMIs are handed to the solver after the congruence
``R = T R̂ T``, ``T = diag(2μ₁, 2μ₁, 2μ₂, 2μ₂)`` (so the box constraint (26) reads ``R̂ ⪰ I``).
A congruence changes no feasible set, only the solver's conditioning; the margins are
imposed and checked in the original coordinates.

References
----------
.. [1] "Stability, Trajectory Following and Formation Control of Wheel Mobile Robot",
   ``paper/wmr-formation-lmi.md``: eq. (8)–(11), (21)–(26), Theorems 1, 2, 4, 5, Lemma 1.
.. [2] ``design/theory.md`` §3–§5 (the spec; it corrects the paper's misprints).
.. [3] S. Boyd, L. El Ghaoui, E. Feron, V. Balakrishnan, *Linear Matrix Inequalities in
   System and Control Theory*, SIAM, 1994: ch. 2 (GEVPs by bisection), ch. 5 and 7 (decay
   rate, invariant ellipsoids and input bounds under state feedback).
"""

from __future__ import annotations

import math
import numbers
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np

from platoon.protocol.constants import DEFAULT_LMI_MARGIN, LMI_CHECK_TOLERANCE
from platoon.protocol.errors import (
    DesignError,
    DesignParameterError,
    InfeasibleDesignError,
    PlatoonDimensionError,
)
from platoon.protocol.scenario import (
    DecayDesign,
    Design,
    GainSpec,
    InputBoundDesign,
    NoiseDesign,
)

# cvxpy and SciPy are imported by the functions that solve (the first solve pays for
# them): the verdict, the log tools and the launcher's summary use only this module's
# numpy half (B, the bounds), and cvxpy's import alone costs about 0.8 s of CPU.
if TYPE_CHECKING:
    import cvxpy as cp

__all__ = [
    "A",
    "B",
    "Certificate",
    "GainResult",
    "as_matrix",
    "design_decay",
    "design_from_spec",
    "design_input_bound",
    "design_noise",
    "ellipsoid_level",
    "follower_noise_bound",
    "gain_from_lyapunov",
    "robust_term_allowance",
    "robust_term_allowance_at",
    "verify_gain",
]


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


#: State matrix of the error dynamics, eq. (8)/(21): ``e = (e_px, e_py, e_vx, e_vy)``.
A: Final[np.ndarray] = _frozen(
    np.array(
        [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    )
)
#: Input matrix of the error dynamics, eq. (8)/(21): ``u`` is the Cartesian acceleration.
B: Final[np.ndarray] = _frozen(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))

_NX: Final[int] = 4
_NU: Final[int] = 2
_I2: Final[np.ndarray] = _frozen(np.eye(_NU))
_I4: Final[np.ndarray] = _frozen(np.eye(_NX))

#: Clarabel settings, passed to every solve (never set globally): its default 1e-8
#: tolerances, spelled out. Tighter ones make phase I end "inaccurate" more often on
#: infeasible input-bound problems, and every point is checked independently anyway.
_CLARABEL_SETTINGS: Final[Mapping[str, Any]] = MappingProxyType(
    {"max_iter": 200, "tol_gap_abs": 1e-8, "tol_gap_rel": 1e-8, "tol_feas": 1e-8}
)
#: Relative width at which the bisection on κ stops (the noise bound scales with √κ, so
#: it is then within 0.05 % of its minimum), and a cap on its solves.
_KAPPA_RTOL: Final[float] = 1e-3
_KAPPA_MAX_SOLVES: Final[int] = 40

_Objective = Literal["gain", "kappa"]


# --------------------------------------------------------------------------- result types


def _json_float(value: float | None) -> float | None:
    """``value`` as a plain float, or ``None`` if it is missing or not finite (JSON)."""
    if value is None or not math.isfinite(value):
        return None
    return float(value)


@dataclass(frozen=True)
class Certificate:
    """What was proved about a gain, checked independently of the solver.

    Attributes
    ----------
    certified : bool
        ``True`` iff every requested LMI holds at the returned ``K`` and ``R = P^{-1}`` by the
        independent numpy check (every entry of `lmi_margins` exceeds
        :data:`~platoon.protocol.constants.LMI_CHECK_TOLERANCE`). For :func:`gain_from_lyapunov` the
        "LMIs" are ``P ≻ 0`` and ``(A+BK)ᵀP + P(A+BK) ≺ 0``.
    closed_loop_eigenvalues : tuple of complex
        Eigenvalues of ``A + B K``.
    spectral_abscissa : float
        Largest real part of `closed_loop_eigenvalues`.
    decay_rate : float or None
        Achieved decay rate ``α'`` of ``V = eᵀ P e``: the largest ``α'`` with
        ``(A+BK)ᵀP + P(A+BK) + α' P ⪯ 0``, i.e. ``-λmax(P^{-1/2}(A_clᵀP + P A_cl)P^{-1/2})``.
        ``‖e‖`` decays at ``α'/2`` (theory.md §3). ``None`` when there is no ``P ≻ 0``.
    alpha : float or None
        Requested decay rate ``α`` of ``V``, or ``None``.
    lmi_margins : dict of str to float
        Name → smallest eigenvalue of the matrix that must be positive definite, computed
        with :func:`numpy.linalg.eigvalsh` from ``K`` and ``R``: ``"R_pos"`` (``R``),
        ``"decay"`` (``-(R Aᵀ + A R + Sᵀ Bᵀ + B S + α R)``), ``"input_bound"``
        (``[[η² R, Sᵀ], [S, I₂]]``), ``"box"`` (``R - 4D``), ``"noise"`` (minus the noise
        LMI), with ``S = K R``; or ``"P_pos"`` and ``"lyapunov"`` for a Lyapunov-equation
        ``P``. When not certified these are the margins at the solver's best attempt
        (phase I), so a negative entry says how far the gain is from certification.
    eta, mu1, mu2, b : float or None
        Parameters of the requested input-bound and noise LMIs, or ``None``.
    kappa : float or None
        Condition number ``κ(R) = κ(P)``; ``‖e(t)‖ ≤ √κ e^{-α' t/2} ‖e(0)‖``.
    noise_bound : float or None
        ``sqrt((b/α) κ(R) Δ_e)``, the bound on ``‖e(∞)‖`` (theory.md §3), when the noise LMI
        is certified and ``Δ_e`` was given.
    p_source : {"lmi", "lyapunov", "none"}
        ``"lmi"``: ``P`` is the inverse of the certifying ``R``. ``"lyapunov"``: ``P`` solves
        ``A_clᵀP + P A_cl = -I``. ``"none"``: ``A + B K`` is not Hurwitz, no ``P ≻ 0`` exists
        and ``P`` is all NaN (never feed it to a controller).
    solver_status : str or None
        cvxpy status of the solve whose point was kept (``None`` if no LMI was solved).
    solve_time_s : float
        Wall time of all the solves, compilation included, in seconds.
    message : str
        One-line, human-readable account of the result.
    disturbance : {"acceleration", "unannounced"}
        What the follower's robust term must dominate (Assumption 2): the predecessor's
        acceleration ``s^{i−1}`` (the paper's law), or the part of it that its command did
        not announce, ``s^{i−1} − u^{i−1}`` (the string-stable law, theory-notes §14).
    """

    certified: bool
    closed_loop_eigenvalues: tuple[complex, ...]
    spectral_abscissa: float
    decay_rate: float | None
    alpha: float | None
    lmi_margins: dict[str, float]
    eta: float | None
    mu1: float | None
    mu2: float | None
    b: float | None
    kappa: float | None
    noise_bound: float | None
    p_source: str
    solver_status: str | None
    solve_time_s: float
    message: str
    disturbance: str = "acceleration"

    def to_dict(self) -> dict[str, Any]:
        """Return the certificate as JSON-friendly builtins.

        Returns
        -------
        dict
            Plain ``bool``/``float``/``str``/``None`` values; the eigenvalues become
            ``[[re, im], ...]``; non-finite numbers become ``None``.
        """
        return {
            "certified": bool(self.certified),
            "closed_loop_eigenvalues": [
                [float(z.real), float(z.imag)] for z in self.closed_loop_eigenvalues
            ],
            "spectral_abscissa": _json_float(self.spectral_abscissa),
            "decay_rate": _json_float(self.decay_rate),
            "alpha": _json_float(self.alpha),
            "lmi_margins": {k: _json_float(v) for k, v in self.lmi_margins.items()},
            "eta": _json_float(self.eta),
            "mu1": _json_float(self.mu1),
            "mu2": _json_float(self.mu2),
            "b": _json_float(self.b),
            "kappa": _json_float(self.kappa),
            "noise_bound": _json_float(self.noise_bound),
            "p_source": self.p_source,
            "solver_status": self.solver_status,
            "solve_time_s": float(self.solve_time_s),
            "message": self.message,
            "disturbance": self.disturbance,
        }


@dataclass(frozen=True, eq=False)
class GainResult:
    """A gain, its Lyapunov matrix and what was proved about them.

    Equality is identity (the fields hold arrays); `K` and `P` are read-only copies.

    Attributes
    ----------
    method : str
        ``"decay"``, ``"input-bound"``, ``"noise"`` or ``"gain"`` (an explicit ``K``).
    K : numpy.ndarray, shape (2, 4)
        Feedback gain of ``u_fb = K e`` (eq. 9/22).
    P : numpy.ndarray, shape (4, 4)
        ``P = R^{-1}`` of ``V = eᵀ P e``, the ``P`` of the follower law (22); see
        :attr:`Certificate.p_source`.
    certificate : Certificate
        The independent check of the requested LMIs.
    """

    method: str
    K: np.ndarray
    P: np.ndarray
    certificate: Certificate = field(repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _frozen(as_matrix(self.K, (_NU, _NX), "K")))
        p = np.array(self.P, dtype=np.float64, copy=True)
        if p.shape != (_NX, _NX):
            raise PlatoonDimensionError(f"P has shape {p.shape}, expected {(_NX, _NX)}")
        object.__setattr__(self, "P", _frozen(p))

    def to_dict(self) -> dict[str, Any]:
        """Return the result as JSON-friendly builtins (nested lists of floats).

        Returns
        -------
        dict
            ``method``, ``K``, ``P`` (NaN entries become ``None``) and ``certificate``
            (see :meth:`Certificate.to_dict`).
        """
        return {
            "method": self.method,
            "K": [[float(x) for x in row] for row in self.K],
            "P": [[_json_float(float(x)) for x in row] for row in self.P],
            "certificate": self.certificate.to_dict(),
        }


# --------------------------------------------------------------------------- validation


def as_matrix(x: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Convert `x` to a finite float64 array of the given shape.

    Parameters
    ----------
    x : array_like
        Nested sequences or an array.
    shape : tuple of int
        Required shape, e.g. ``(2, 4)`` for ``K`` or ``(4,)`` for ``e``.
    name : str
        Name of the matrix, used in the error message.

    Returns
    -------
    numpy.ndarray
        A new float64 array (never a view of `x`).

    Raises
    ------
    PlatoonDimensionError
        If `x` is not a real array, has another shape, or has non-finite entries. The
        message names the matrix and both shapes.
    """
    try:
        array = np.array(x, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise PlatoonDimensionError(
            f"{name} must be a real array of shape {shape}, got {type(x).__name__} ({exc})"
        ) from exc
    if array.shape != tuple(shape):
        raise PlatoonDimensionError(f"{name} has shape {array.shape}, expected {tuple(shape)}")
    if not np.all(np.isfinite(array)):
        raise PlatoonDimensionError(f"{name} has non-finite entries: {array.tolist()}")
    return array


def _check_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Return `value` as a float after checking it is a finite real ``> 0`` (or ``>= 0``).

    Raises
    ------
    DesignError
        Naming the parameter and the offending value.
    """
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    number = float(value) if ok else math.nan
    if not (math.isfinite(number) and (number >= 0.0 if allow_zero else number > 0.0)):
        bound = ">= 0" if allow_zero else "> 0"
        raise DesignParameterError(f"{name} must be a finite real number {bound}, got {value!r}")
    return number


def _optional_positive(name: str, value: Any) -> float | None:
    return None if value is None else _check_positive(name, value)


def ellipsoid_level(P: Any, e: Any) -> float:
    r"""Return the level ``eᵀ P e`` of the error `e` in the ellipsoid of `P`.

    With ``P = R^{-1}`` from :func:`design_input_bound`, ``e(0)`` lies in the invariant
    ellipsoid ``E = {e : eᵀ R^{-1} e ≤ 1}`` of Theorem 2 iff the level is ``≤ 1``; then
    ``‖K e(t)‖ < η`` for all ``t`` (theory.md §3).

    .. math:: \ell(e) = e^\mathsf{T} P e

    Parameters
    ----------
    P : array_like, shape (4, 4)
        Lyapunov matrix.
    e : array_like, shape (4,)
        Error ``(e_px, e_py, e_vx, e_vy)``.

    Returns
    -------
    float
        ``eᵀ P e``.
    """
    p = as_matrix(P, (_NX, _NX), "P")
    v = as_matrix(e, (_NX,), "e")
    return float(v @ p @ v)


# --------------------------------------------------------------------------- LMI data


@dataclass(frozen=True)
class _Problem:
    """The LMIs requested from one design or verification (internal)."""

    method: str
    alpha: float
    margin: float
    eta: float | None = None
    mu1: float | None = None
    mu2: float | None = None
    b: float | None = None
    K: np.ndarray | None = None  # fixed gain (verification), or None (design: S is free)

    @property
    def input_bound(self) -> bool:
        return self.eta is not None

    @property
    def homogeneous(self) -> bool:
        """Without the input bound every LMI is homogeneous in (R, S): scale is free."""
        return not self.input_bound

    @property
    def box(self) -> np.ndarray | None:
        """``D = diag(μ₁², μ₁², μ₂², μ₂²)`` of constraint (26), or ``None``."""
        if self.mu1 is None or self.mu2 is None:
            return None
        return np.diag([self.mu1**2, self.mu1**2, self.mu2**2, self.mu2**2])

    @property
    def scaling(self) -> np.ndarray:
        """Diagonal ``T`` of the congruence ``R = T R̂ T`` handed to the solver."""
        if self.mu1 is None or self.mu2 is None:
            return np.eye(_NX)
        return np.diag([2 * self.mu1, 2 * self.mu1, 2 * self.mu2, 2 * self.mu2])

    def describe(self) -> str:
        parts = [f"alpha={self.alpha:g}"]
        if self.input_bound:
            parts += [f"eta={self.eta:g}", f"mu1={self.mu1:g}", f"mu2={self.mu2:g}"]
        if self.b is not None:
            parts.append(f"b={self.b:g}")
        return ", ".join(parts)

    def lmi_names(self) -> str:
        names = "the Theorem 2 LMIs" if self.input_bound else "the Theorem 1 LMI"
        return names + (" and the noise LMI" if self.b is not None else "")


def _make_problem(
    method: str,
    alpha: Any,
    margin: Any,
    *,
    eta: Any = None,
    mu1: Any = None,
    mu2: Any = None,
    b: Any = None,
    K: np.ndarray | None = None,
) -> _Problem:
    given = [name for name, v in (("eta", eta), ("mu1", mu1), ("mu2", mu2)) if v is not None]
    if given and len(given) != 3:
        raise DesignParameterError(
            f"eta, mu1 and mu2 (Theorem 2) must be given together; got only {', '.join(given)}"
        )
    return _Problem(
        method=method,
        alpha=_check_positive("alpha", alpha),
        margin=_check_positive("margin", margin),
        eta=_optional_positive("eta", eta),
        mu1=_optional_positive("mu1", mu1),
        mu2=_optional_positive("mu2", mu2),
        b=_optional_positive("b", b),
        K=K,
    )


def _sym(x: Any) -> Any:
    return 0.5 * (x + x.T)


def _lmi_blocks(
    p: _Problem, R: Any, S: Any, one: Any
) -> dict[str, tuple[cp.Expression, np.ndarray]]:
    """cvxpy side: name → (matrix that must be ≻ 0, diagonal metric ``W`` of its scaling).

    ``one`` multiplies the constant terms (``1`` normally; the homogenising variable ``s``
    in the min-κ problem with an input bound).
    """
    import cvxpy as cp
    import scipy.linalg

    T = p.scaling
    decay = R @ A.T + A @ R + S.T @ B.T + B @ S + p.alpha * R
    blocks: dict[str, tuple[cp.Expression, np.ndarray]] = {
        "R_pos": (R, T),
        "decay": (-decay, T),
    }
    box = p.box
    if p.eta is not None and box is not None:
        blocks["input_bound"] = (
            cp.bmat([[p.eta**2 * R, S.T], [S, one * _I2]]),
            scipy.linalg.block_diag(T, _I2),
        )
        blocks["box"] = (R - 4 * one * box, T)
    if p.b is not None:
        blocks["noise"] = (
            -cp.bmat([[decay, B @ S], [S.T @ B.T, -p.b * R]]),
            scipy.linalg.block_diag(T, T),
        )
    return blocks


def _geq(F: Any, W: np.ndarray, rhs: Any) -> cp.Constraint:
    """``W^{-1} F W^{-1} ⪰ rhs``, symmetrised explicitly (cvxpy would do it silently)."""
    w_inv = np.diag(1.0 / np.diag(W))
    return _sym(w_inv @ F @ w_inv - rhs) >> 0


def _lmi_margins(p: _Problem, K: np.ndarray, R: np.ndarray) -> dict[str, float]:
    """numpy side, independent of the cvxpy model: the margins at ``K`` and ``R``."""

    def lam_min(x: np.ndarray) -> float:
        return float(np.linalg.eigvalsh(_sym(x))[0])

    S = K @ R
    decay = R @ A.T + A @ R + S.T @ B.T + B @ S + p.alpha * R
    margins = {"R_pos": lam_min(R), "decay": lam_min(-decay)}
    box = p.box
    if p.eta is not None and box is not None:
        margins["input_bound"] = lam_min(np.block([[p.eta**2 * R, S.T], [S, _I2]]))
        margins["box"] = lam_min(R - 4 * box)
    if p.b is not None:
        margins["noise"] = lam_min(-np.block([[decay, B @ S], [S.T @ B.T, -p.b * R]]))
    return margins


def _passes(margins: Mapping[str, float]) -> bool:
    return all(v > LMI_CHECK_TOLERANCE for v in margins.values())


def _worst(margins: Mapping[str, float]) -> str:
    name = min(margins, key=lambda k: margins[k])
    return f"{margins[name]:.3g} ({name})"


# --------------------------------------------------------------------------- solving


@dataclass(frozen=True)
class _Candidate:
    K: np.ndarray
    R: np.ndarray
    margins: dict[str, float]
    status: str
    phase: str


@dataclass(frozen=True)
class _Outcome:
    best: _Candidate  # the certified point, or phase I's best attempt
    certified: bool
    t_star: float  # phase I's optimal common margin (solver coordinates)
    phase1_status: str
    solve_time_s: float
    notes: tuple[str, ...]


def _solve(problem: cp.Problem) -> tuple[str, float]:
    """Solve with Clarabel (settings passed per call); return (status, wall time)."""
    import cvxpy as cp

    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # cvxpy warns on OPTIMAL_INACCURATE; the status is handled (and reported) here.
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            problem.solve(solver=cp.CLARABEL, **_CLARABEL_SETTINGS)
    except cp.SolverError as exc:
        return f"solver_error: {exc}", time.perf_counter() - start
    return str(problem.status), time.perf_counter() - start


def _usable(status: str) -> bool:
    """A status whose point is examined at all; every point must still pass the numpy check."""
    import cvxpy as cp

    return status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


def _optimal(status: str) -> bool:
    """Clarabel solved the problem to its tolerances (``OPTIMAL``, not merely inaccurate)."""
    import cvxpy as cp

    return status == cp.OPTIMAL


def _variables(p: _Problem) -> tuple[cp.Variable, Any, Any]:
    """``R = T R̂ T`` and ``S = Ŝ T`` (design) or ``S = K R`` (verification)."""
    import cvxpy as cp

    T = p.scaling
    r_hat = cp.Variable((_NX, _NX), symmetric=True, name="R_hat")
    R = T @ r_hat @ T
    S = cp.Variable((_NU, _NX), name="S_hat") @ T if p.K is None else p.K @ R
    return r_hat, R, S


def _candidate(
    p: _Problem, R_val: np.ndarray, S_val: np.ndarray, status: str, phase: str
) -> _Candidate:
    R_val = _sym(np.asarray(R_val, dtype=np.float64))
    if p.K is None:
        K = np.linalg.solve(R_val, np.asarray(S_val, dtype=np.float64).T).T  # S R^{-1}
    else:
        K = p.K
    return _Candidate(K=K, R=R_val, margins=_lmi_margins(p, K, R_val), status=status, phase=phase)


def _phase1(p: _Problem) -> tuple[_Candidate, float, str, float]:
    r"""Maximise the common margin ``t`` (always feasible, bounded).

    With an input bound: ``W^{-1} F_i W^{-1} ⪰ margin·W^{-2} + t I`` for every LMI ``F_i ≻ 0``,
    so ``t* ≥ 0`` iff the LMIs hold with the margin (``t ≤ 1`` through the ``I₂`` block).
    Homogeneous LMIs: ``F_i ⪰ t I`` and ``R ⪯ I`` (normalisation); ``t* > 0`` iff they are
    strictly feasible, and the point is rescaled so that ``R ⪰ I`` and the margins are
    at least ``margin``.
    """
    import cvxpy as cp

    r_hat, R, S = _variables(p)
    t = cp.Variable(name="t")
    offset = 0.0 if p.homogeneous else p.margin
    constraints = []
    for F, W in _lmi_blocks(p, R, S, 1.0).values():
        w_inv2 = np.diag(1.0 / np.diag(W) ** 2)
        constraints.append(_geq(F, W, offset * w_inv2 + t * np.eye(W.shape[0])))
    if p.homogeneous:
        constraints.append(_sym(_I4 - r_hat) >> 0)
    problem = cp.Problem(cp.Maximize(t), constraints)
    status, elapsed = _solve(problem)
    if not _usable(status) or t.value is None or r_hat.value is None:
        raise DesignError(
            f"{p.method} LMI search for {p.describe()} failed: Clarabel returned "
            f"{status!r} on the phase-I (maximum-margin) problem, which is always feasible"
        )
    t_star = float(t.value)
    R_val, S_val = np.asarray(R.value), np.asarray(S.value)
    if p.homogeneous:
        lam = float(np.linalg.eigvalsh(_sym(R_val))[0])
        scale = 1.0 / lam if lam > 0 else 1.0
        if t_star > 0:
            scale = max(scale, p.margin / t_star)
        R_val, S_val = scale * R_val, scale * S_val
    return _candidate(p, R_val, S_val, status, "phase I"), t_star, status, elapsed


def _min_gain(p: _Problem) -> tuple[_Candidate | None, str, float]:
    r"""``min ‖S‖₂`` over the homogeneous LMIs with ``R ⪰ I`` (design only).

    Since ``R ⪰ I``, ``‖K‖₂ = ‖S R^{-1}‖₂ ≤ ‖S‖₂``: this minimises a bound on the gain.
    """
    import cvxpy as cp

    r_hat, R, S = _variables(p)
    constraints = [
        _geq(F, W, p.margin * np.diag(1.0 / np.diag(W) ** 2))
        for F, W in _lmi_blocks(p, R, S, 1.0).values()
    ]
    constraints.append(_sym(r_hat - _I4) >> 0)  # R ⪰ I (T = I: no input bound)
    problem = cp.Problem(cp.Minimize(cp.sigma_max(S)), constraints)
    status, elapsed = _solve(problem)
    if not _usable(status) or r_hat.value is None:
        return None, status, elapsed
    return _candidate(p, R.value, S.value, status, "phase II (min |S|_2)"), status, elapsed


def _min_kappa(p: _Problem, upper: _Candidate) -> tuple[_Candidate, str, float, int]:
    r"""Minimise ``κ(R)`` by bisection on ``κ`` (a generalized-eigenvalue problem).

    For fixed ``κ`` the test problem maximises the common margin ``t`` subject to
    ``I ⪯ R̃ ⪯ κ I``. With an input bound the LMIs are not homogeneous; with
    ``R̃ = sR``, ``S̃ = sS`` (``s > 0``) every constraint, multiplied by ``s``, stays linear in
    ``(R̃, S̃, s)``: ``s·[[η²R, Sᵀ], [S, I]] = [[η²R̃, S̃ᵀ], [S̃, sI]]``,
    ``s(R - 4D) = R̃ - 4sD``, and the margin becomes ``s·margin``. ``κ`` is accepted when
    ``t* ≥ 0`` and the point passes the numpy check. Bisection (on ``log κ``, from ``1`` to
    ``κ`` of the phase-I point, to relative width :data:`_KAPPA_RTOL`) rather than a direct
    ``min κ`` because the direct problem stalls in Clarabel for the tiny paper gains; it
    also returns the maximum-margin point of the near-optimal set, where the optimum
    itself is a whole face (for the noise design, ``k_v`` spans about [-2.7, -0.4] at
    ``κ*``). ``κ`` is a cvxpy Parameter, so the problem is compiled once.
    """
    import cvxpy as cp

    r_hat, R, S = _variables(p)
    T = p.scaling
    one: Any = 1.0 if p.homogeneous else cp.Variable(nonneg=True, name="s")
    t = cp.Variable(name="t")
    kappa = cp.Parameter(pos=True, name="kappa")
    constraints = []
    for F, W in _lmi_blocks(p, R, S, one).values():
        w_inv2 = np.diag(1.0 / np.diag(W) ** 2)
        constraints.append(_geq(F, W, one * p.margin * w_inv2 + t * np.eye(W.shape[0])))
    t_inv2 = np.diag(1.0 / np.diag(T) ** 2)
    constraints.append(_geq(R, T, t_inv2))  # R̃ ⪰ I
    constraints.append(_sym(kappa * t_inv2 - r_hat) >> 0)  # R̃ ⪯ κ I
    problem = cp.Problem(cp.Maximize(t), constraints)

    best, lo, hi = upper, 1.0, float(np.linalg.cond(upper.R))
    status, elapsed, solves = upper.status, 0.0, 0
    while hi / lo > 1.0 + _KAPPA_RTOL and solves < _KAPPA_MAX_SOLVES:
        kappa.value = math.sqrt(lo * hi)
        trial_status, dt = _solve(problem)
        elapsed, solves = elapsed + dt, solves + 1
        accepted = False
        if _usable(trial_status) and t.value is not None and t.value >= 0:
            s_val = 1.0 if p.homogeneous else float(one.value)
            if s_val > 0:
                cand = _candidate(
                    p, R.value / s_val, S.value / s_val, trial_status, "min kappa (bisection)"
                )
                accepted = _passes(cand.margins)
        if accepted:
            best, status, hi = cand, trial_status, float(kappa.value)
        else:
            lo = float(kappa.value)
    return best, status, elapsed, solves


def _search(p: _Problem, objective: _Objective | None) -> _Outcome:
    """Phase I, then phase II if `objective`; keep the best point that passes the check."""
    first, t_star, status1, total = _phase1(p)
    if not _passes(first.margins):
        return _Outcome(first, False, t_star, status1, total, ())
    best, notes = first, []
    if objective == "kappa":
        best, _, time2, solves = _min_kappa(p, first)
        total += time2
        if best is first:
            notes.append(f"the bisection on kappa ({solves} solves) kept the phase-I point")
        else:
            notes.append(f"kappa minimised by bisection ({solves} solves)")
    elif objective == "gain":
        second, status2, time2 = _min_gain(p)
        total += time2
        if second is None:
            notes.append(f"phase II returned {status2!r}; kept the phase-I point")
        elif not _passes(second.margins):
            notes.append(
                f"phase II point ({status2}) failed the numpy check with margin "
                f"{_worst(second.margins)}; kept the phase-I point"
            )
        else:
            best = second
    return _Outcome(best, True, t_star, status1, total, tuple(notes))


def _infeasible(p: _Problem, out: _Outcome, hint: str) -> DesignError:
    """The error for a design whose LMIs could not be certified.

    Infeasibility is established only by a phase-I solve that Clarabel reports as
    ``OPTIMAL`` with a common margin ``t* ≤ 0`` (``≤ LMI_CHECK_TOLERANCE`` when the LMIs
    are homogeneous, where ``t*`` is scale-free); anything else is an undecided
    :class:`DesignError`.
    """
    threshold = LMI_CHECK_TOLERANCE if p.homogeneous else 0.0
    margins = ", ".join(f"{k}={v:.3g}" for k, v in out.best.margins.items())
    if _optimal(out.phase1_status) and out.t_star <= threshold:
        return InfeasibleDesignError(
            f"{p.method} design infeasible for {p.describe()}: no R, S satisfy "
            f"{p.lmi_names()} ({hint}); the largest common LMI margin is t*={out.t_star:.3g} "
            f"(numpy margins at that point: {margins})"
        )
    suggestion = ", though t* < 0 suggests they are infeasible" if out.t_star < 0 else ""
    return DesignError(
        f"{p.method} design for {p.describe()} could not be certified: the maximum-margin "
        f"solve returned {out.phase1_status!r} with t*={out.t_star:.3g} and its point fails "
        f"the numpy check ({margins}); the feasibility of {p.lmi_names()} is undecided"
        f"{suggestion}"
    )


# --------------------------------------------------------------------------- certificates


def _closed_loop(K: np.ndarray) -> tuple[np.ndarray, tuple[complex, ...], float]:
    a_cl = A + B @ K
    eigenvalues = np.linalg.eigvals(a_cl)
    order = np.lexsort((eigenvalues.imag, eigenvalues.real))
    eig = tuple(complex(z) for z in eigenvalues[order])
    return a_cl, eig, float(max(z.real for z in eig))


def _decay_rate(a_cl: np.ndarray, P: np.ndarray) -> float | None:
    """``-λmax`` of the pencil ``(A_clᵀP + P A_cl, P)``; ``None`` unless ``P ≻ 0``."""
    if not np.all(np.isfinite(P)) or np.linalg.eigvalsh(P)[0] <= 0:
        return None
    import scipy.linalg

    q = _sym(a_cl.T @ P + P @ a_cl)
    return float(-scipy.linalg.eigh(q, P, eigvals_only=True)[-1])


def _noise_bound(p: _Problem, kappa: float, delta_e: float | None) -> float | None:
    if p.b is None or delta_e is None:
        return None
    return math.sqrt(p.b / p.alpha * kappa * delta_e)


def _result_from_lmi(
    p: _Problem, out: _Outcome, delta_e: float | None, method: str, note: str = ""
) -> GainResult:
    """Build the result of a certified LMI search (``P = R^{-1}``)."""
    best = out.best
    P = _sym(np.linalg.inv(best.R))
    a_cl, eig, abscissa = _closed_loop(best.K)
    kappa = float(np.linalg.cond(best.R))
    noise_bound = _noise_bound(p, kappa, delta_e)
    parts = [
        f"certified by the numpy check: {p.lmi_names()} for {p.describe()} "
        f"(smallest margin {_worst(best.margins)}); R from {best.phase}",
        *out.notes,
    ]
    if noise_bound is not None:
        parts.append(f"|e(inf)| <= sqrt((b/alpha) kappa Delta_e) = {noise_bound:.3g}")
    if note:
        parts.append(note)
    certificate = Certificate(
        certified=True,
        closed_loop_eigenvalues=eig,
        spectral_abscissa=abscissa,
        decay_rate=_decay_rate(a_cl, P),
        alpha=p.alpha,
        lmi_margins=dict(best.margins),
        eta=p.eta,
        mu1=p.mu1,
        mu2=p.mu2,
        b=p.b,
        kappa=kappa,
        noise_bound=noise_bound,
        p_source="lmi",
        solver_status=best.status,
        solve_time_s=out.solve_time_s,
        message="; ".join(parts),
    )
    return GainResult(method=method, K=best.K, P=P, certificate=certificate)


def _lyapunov_p(a_cl: np.ndarray) -> np.ndarray:
    """``P`` solving ``A_clᵀ P + P A_cl = -I`` (scipy solves ``a X + X aᴴ = q``)."""
    import scipy.linalg

    return _sym(scipy.linalg.solve_continuous_lyapunov(a_cl.T, -_I4))


# --------------------------------------------------------------------------- public designs


def design_decay(alpha: float, *, margin: float = DEFAULT_LMI_MARGIN) -> GainResult:
    r"""Design ``K`` for decay rate `alpha` of ``V = eᵀ R^{-1} e`` (Theorem 1 / 4).

    Solves eq. (10) (eq. (23) for a follower)

    .. math::

        R \succ 0, \qquad R A^\mathsf{T} + A R + S^\mathsf{T} B^\mathsf{T} + B S + \alpha R
        \prec 0, \qquad K = S R^{-1},

    which gives ``V̇ ≤ -α V``, so ``‖e(t)‖ ≤ √κ(R) e^{-α t/2} ‖e(0)‖`` (theory.md §3).

    The LMI is homogeneous in ``(R, S)``, so it fixes neither scale nor gain size. We
    normalise ``R ⪰ I`` and minimise ``‖S‖₂``: because ``‖R^{-1}‖₂ ≤ 1``, this minimises an
    upper bound on ``‖K‖₂``, so the gains are the most moderate ones that still achieve
    ``α`` (the decay rate is then ``α`` up to the margin, and ``κ(R)`` may be large).

    Parameters
    ----------
    alpha : float
        Required decay rate of ``V`` (``> 0``); ``‖e‖`` decays at ``α/2``.
    margin : float, optional
        The strict LMI is solved as ``⪯ -margin·I`` (with ``R ⪰ I``).

    Returns
    -------
    GainResult
        ``method="decay"``, ``P = R^{-1}``, certified by the numpy check.

    Raises
    ------
    DesignError
        If a parameter is invalid or the solver fails (the LMI is feasible for every
        ``α > 0``: ``(A, B)`` is controllable).

    References
    ----------
    Paper Theorem 1, eq. (10); Theorem 4, eq. (23); theory.md §3 "Theorem 1", §4.
    """
    p = _make_problem("decay", alpha, margin)
    out = _search(p, "gain")
    if not out.certified:
        raise _infeasible(p, out, "unexpected: (A, B) is controllable")
    return _result_from_lmi(p, out, None, "decay")


def design_input_bound(
    alpha: float,
    eta: float,
    mu1: float,
    mu2: float,
    *,
    b: float | None = None,
    delta_e: float | None = None,
    margin: float = DEFAULT_LMI_MARGIN,
) -> GainResult:
    r"""Design ``K`` with decay `alpha` and ``‖K e(t)‖ < η`` from the error box (Theorem 2 / 5).

    Solves eq. (11) and the two constraints of Theorem 2 (eq. (24)–(26) for a follower):

    .. math::

        R A^\mathsf{T} + A R + S^\mathsf{T} B^\mathsf{T} + B S + \alpha R \prec 0, \qquad
        \begin{bmatrix} \eta^2 R & S^\mathsf{T} \\ S & I_2 \end{bmatrix} \succ 0, \qquad
        R \succ 4 D, \quad D = \operatorname{diag}(\mu_1^2, \mu_1^2, \mu_2^2, \mu_2^2),

    with ``K = S R^{-1}``. ``R ≻ 4D`` puts the box ``|e_p| ≤ μ₁``, ``|e_v| ≤ μ₂`` inside the
    invariant ellipsoid ``E = {eᵀ R^{-1} e ≤ 1}`` and the Schur complement gives
    ``‖K e‖ ≤ η`` on ``E`` (theory.md §3 "Theorem 2"); use :func:`ellipsoid_level` to check
    ``e(0) ∈ E``.

    This is a feasibility problem. We return its *maximum-margin* point (phase I: the
    largest common margin of all the LMIs, in the solver's scaled coordinates), the most
    robust solution to round-off and to rounding of ``K``. If `b` is given, the noise LMI
    of :func:`design_noise` is imposed too (so Lemma 1 holds with the same ``P``), and
    ``κ(R)``, which sets the noise bound, is minimised among the certified points.

    Parameters
    ----------
    alpha : float
        Required decay rate of ``V`` (``> 0``).
    eta : float
        Bound on the feedback ``‖u_fb‖ = ‖K e‖`` (``> 0``).
    mu1, mu2 : float
        Half-widths of the initial error box for position and velocity (``> 0``).
    b : float, optional
        Noise gain ``b`` of Lemma 1; if given, the noise LMI is imposed jointly.
    delta_e : float, optional
        ``Δ_e = max ‖δ‖²``; with `b`, the certificate reports the noise bound.
    margin : float, optional
        Strict LMIs ``X ≻ 0`` are solved as ``X ⪰ margin·I`` in the original coordinates.

    Returns
    -------
    GainResult
        ``method="input-bound"``, ``P = R^{-1}``, certified by the numpy check.

    Raises
    ------
    InfeasibleDesignError
        If no ``R, S`` satisfy the LMIs; the message names alpha, eta, mu1, mu2 (and b).
    DesignError
        If a parameter is invalid or the solver fails.

    References
    ----------
    Paper Theorem 2, eq. (11); Theorem 5, eq. (24)–(26); Lemma 1; theory.md §3, §5 (§4.1).
    """
    p = _make_problem("input-bound", alpha, margin, eta=eta, mu1=mu1, mu2=mu2, b=b)
    delta = None if delta_e is None else _check_positive("delta_e", delta_e, allow_zero=True)
    out = _search(p, "kappa" if p.b is not None else None)
    if not out.certified:
        hint = "eta too small for mu1/mu2, or alpha too large"
        if p.b is not None:
            hint += ", or b too small"
        raise _infeasible(p, out, hint)
    return _result_from_lmi(p, out, delta, "input-bound")


def design_noise(
    alpha: float,
    b: float,
    *,
    delta_e: float | None = None,
    margin: float = DEFAULT_LMI_MARGIN,
) -> GainResult:
    r"""Design ``K`` minimising the steady-state bound under measurement noise (theory.md §3).

    With ``ẽ = e + δ`` the closed loop is ``ė = (A+BK)e + BKδ``. Requiring
    ``V̇ + αV - b δᵀPδ < 0`` (eq. 13 with ``Q = P``) and applying the congruence
    ``diag(R, R)`` gives the LMI

    .. math::

        \begin{bmatrix}
            A R + R A^\mathsf{T} + B S + S^\mathsf{T} B^\mathsf{T} + \alpha R & B S \\
            S^\mathsf{T} B^\mathsf{T} & -b R
        \end{bmatrix} \prec 0, \qquad I \preceq R \preceq \kappa I, \qquad K = S R^{-1},

    and Lemma 1 (eq. 14) then bounds

    .. math:: \|e(\infty)\|^2 \le \frac{b}{\alpha}\, \kappa(R)\, \Delta_e,
        \qquad \Delta_e = \max \|\delta\|^2 .

    The LMI is scale-free in ``R``, so the bound is minimised by minimising ``κ``. This is
    theory.md's reconstruction of the design that the paper's text omits; its (1,1) block
    is the decay LMI (10), so the gain also decays at ``α``.

    ``κ`` is minimised by bisection to a relative width of 1e-3, and the point returned is
    the maximum-margin one at the final ``κ``. The minimiser is not unique: for
    ``α = 0.04, b = 1.55`` (``κ* ≈ 1.0408``) the ``κ``-optimal gains form a segment with
    ``k_p ≈ -1.0…-1.05`` and ``k_v`` from about ``-2.7`` to ``-0.4``. theory.md's
    ``K ≈ [[-1.02, 0, -1.05, 0], [0, -1.02, 0, -1.05]]`` is one point of it; this function
    may return another, with the same bound.

    The paper's §5.2 gain ``(-1.6724, -0.7615)`` lies *on the boundary* of this LMI for
    ``α = 0.04``: :func:`verify_gain` certifies it for ``b = 1.6`` but not for ``b = 1.55``
    (margin about ``-1e-6``), consistent with a design that minimised ``b``.

    Parameters
    ----------
    alpha : float
        Decay rate of ``V`` (``> 0``).
    b : float
        Noise gain of Lemma 1 (``> 0``).
    delta_e : float, optional
        ``Δ_e = max ‖δ‖²`` (``≥ 0``); if given, the certificate reports
        ``noise_bound = sqrt((b/α) κ Δ_e)``.
    margin : float, optional
        The strict LMI is solved as ``⪯ -margin·I``.

    Returns
    -------
    GainResult
        ``method="noise"``, ``P = R^{-1}``, certified by the numpy check.

    Raises
    ------
    InfeasibleDesignError
        If the noise LMI has no solution (``b`` too small for ``α``); names alpha and b.
    DesignError
        If a parameter is invalid or the solver fails.

    References
    ----------
    Paper §2.2.3, Lemma 1 (eq. 13–14), §3.3.3; theory.md §3 "Noisy measurements", §5 (§5.2).
    """
    p = _make_problem("noise", alpha, margin, b=b)
    delta = None if delta_e is None else _check_positive("delta_e", delta_e, allow_zero=True)
    out = _search(p, "kappa")
    if not out.certified:
        raise _infeasible(p, out, "b too small for this alpha")
    return _result_from_lmi(p, out, delta, "noise")


def gain_from_lyapunov(K: Any) -> GainResult:
    r"""Take `K` as given and compute ``P`` from the Lyapunov equation.

    .. math:: (A + B K)^\mathsf{T} P + P (A + B K) = -I

    No decay rate is requested (``alpha`` is ``None``); the certificate reports the
    achieved one. Use :func:`verify_gain` to certify a gain against the paper's LMIs.

    Parameters
    ----------
    K : array_like, shape (2, 4)
        Gain of ``u_fb = K e``.

    Returns
    -------
    GainResult
        ``method="gain"``, ``p_source="lyapunov"``; ``certified`` means ``P ≻ 0`` and the
        Lyapunov residual ``-I`` is negative definite by the numpy check.

    Raises
    ------
    PlatoonDimensionError
        If `K` is not a finite (2, 4) array.
    DesignError
        If ``A + B K`` is not Hurwitz (the message lists its eigenvalues).

    References
    ----------
    theory.md §5 ("let a scenario pin an explicit K"); scipy.linalg.solve_continuous_lyapunov.
    """
    start = time.perf_counter()
    gain = as_matrix(K, (_NU, _NX), "K")
    a_cl, eig, abscissa = _closed_loop(gain)
    if not abscissa < 0:
        raise DesignError(
            f"A+BK is not Hurwitz for K={gain.tolist()}: eigenvalues "
            f"{[complex(round(z.real, 6), round(z.imag, 6)) for z in eig]}, so no P > 0 solves "
            "the Lyapunov equation"
        )
    P = _lyapunov_p(a_cl)
    margins = {
        "P_pos": float(np.linalg.eigvalsh(P)[0]),
        "lyapunov": float(np.linalg.eigvalsh(-_sym(a_cl.T @ P + P @ a_cl))[0]),
    }
    certified = _passes(margins)
    certificate = Certificate(
        certified=certified,
        closed_loop_eigenvalues=eig,
        spectral_abscissa=abscissa,
        decay_rate=_decay_rate(a_cl, P),
        alpha=None,
        lmi_margins=margins,
        eta=None,
        mu1=None,
        mu2=None,
        b=None,
        kappa=float(np.linalg.cond(P)),
        noise_bound=None,
        p_source="lyapunov",
        solver_status=None,
        solve_time_s=time.perf_counter() - start,
        message=(
            f"explicit K; P solves (A+BK)'P + P(A+BK) = -I (smallest margin {_worst(margins)})"
        ),
    )
    return GainResult(method="gain", K=gain, P=P, certificate=certificate)


def verify_gain(
    K: Any,
    *,
    alpha: float,
    eta: float | None = None,
    mu1: float | None = None,
    mu2: float | None = None,
    b: float | None = None,
    delta_e: float | None = None,
    margin: float = DEFAULT_LMI_MARGIN,
) -> GainResult:
    r"""Certify an explicit `K` against Theorem 1 (and Theorem 2, and the noise LMI).

    With ``K`` fixed, ``S = K R`` is linear in ``R``, so the LMIs of :func:`design_decay`,
    :func:`design_input_bound` (if `eta`, `mu1`, `mu2` are given) and :func:`design_noise`
    (if `b` is given) become LMIs in ``R`` alone, e.g. eq. (10):

    .. math:: R (A + BK)^\mathsf{T} + (A + BK) R + \alpha R \prec 0, \qquad R \succ 0 .

    The search maximises the common margin (phase I), which decides certification; it then
    minimises ``κ(R)`` (phase II), which sets the noise bound with `b` and the norm envelope
    of the verdict's ``decay`` check in every case. Not being
    certified is a result, not an error: ``certified`` is ``False`` and the margins of the
    best attempt show how far `K` is from it. Decay alone is certified iff the spectral
    abscissa of ``A + BK`` is below ``-α/2``.

    The default margin (1e-7) is far below the margins with which the paper's printed
    §4.1/§5.1 gains pass Theorem 2 (about 3e-4), so the paper's ``ε₀ = 2e-9`` is not needed.

    Parameters
    ----------
    K : array_like, shape (2, 4)
        Gain of ``u_fb = K e``.
    alpha : float
        Decay rate of ``V`` to certify (``> 0``).
    eta, mu1, mu2 : float, optional
        Theorem 2 parameters; all three or none.
    b : float, optional
        Noise gain of Lemma 1; adds the noise LMI.
    delta_e : float, optional
        ``Δ_e = max ‖δ‖²``; used only with `b`, for ``noise_bound``.
    margin : float, optional
        Strict LMIs are solved with this margin (original coordinates).

    Returns
    -------
    GainResult
        ``method="gain"``. ``P`` is ``R^{-1}`` of the certifying ``R``
        (``p_source="lmi"``); otherwise the Lyapunov-equation ``P`` if ``A + BK`` is
        Hurwitz (``"lyapunov"``), else all NaN (``"none"``).

    Raises
    ------
    PlatoonDimensionError
        If `K` is not a finite (2, 4) array.
    DesignError
        If a parameter is invalid or the solver fails outright.

    References
    ----------
    Paper Theorems 1, 2, 4, 5 (eq. 10, 11, 23–26), Lemma 1; theory.md §3, §5 "Checked".
    """
    gain = as_matrix(K, (_NU, _NX), "K")
    p = _make_problem("gain", alpha, margin, eta=eta, mu1=mu1, mu2=mu2, b=b, K=gain)
    delta = None if delta_e is None else _check_positive("delta_e", delta_e, allow_zero=True)
    # Minimise kappa(R) whatever the LMIs: the verdict's norm envelope scales with
    # sqrt(kappa), and the noise bound with it (docs/verdicts.md).
    out = _search(p, "kappa")
    if out.certified:
        return _result_from_lmi(p, out, delta, "gain")

    if _optimal(out.phase1_status):
        verdict = "no R satisfies"
    else:
        verdict = f"inconclusive search ({out.phase1_status}) for an R satisfying"
    a_cl, eig, abscissa = _closed_loop(gain)
    if abscissa < 0:
        P, source = _lyapunov_p(a_cl), "lyapunov"
        p_note = "P from the Lyapunov equation (A+BK)'P + P(A+BK) = -I"
    else:
        P, source = np.full((_NX, _NX), np.nan), "none"
        p_note = f"A+BK is not Hurwitz (spectral abscissa {abscissa:.3g}); P is NaN"
    certificate = Certificate(
        certified=False,
        closed_loop_eigenvalues=eig,
        spectral_abscissa=abscissa,
        decay_rate=_decay_rate(a_cl, P),
        alpha=p.alpha,
        lmi_margins=dict(out.best.margins),
        eta=p.eta,
        mu1=p.mu1,
        mu2=p.mu2,
        b=p.b,
        kappa=float(np.linalg.cond(P)) if source == "lyapunov" else None,
        noise_bound=None,
        p_source=source,
        solver_status=out.best.status,
        solve_time_s=out.solve_time_s,
        message=(
            f"NOT certified: {verdict} {p.lmi_names()} for {p.describe()} (largest common "
            f"margin t*={out.t_star:.3g}, numpy margin {_worst(out.best.margins)}); {p_note}"
        ),
    )
    return GainResult(method="gain", K=gain, P=P, certificate=certificate)


# --------------------------------------------------------------------------- dispatch


def design_from_spec(spec: Design, *, delta_e: float | None) -> GainResult:
    """Run the design that a robot's validated ``design`` table asks for.

    The spec is the scenario schema's model (:data:`platoon.protocol.scenario.Design`),
    which is the only validation of it: which parameters each method needs and admits is
    the schema's (docs/scenarios.md).

    ==================  ===============================  ==================================
    model               parameters (optional)            runs
    ==================  ===============================  ==================================
    ``DecayDesign``     alpha                            :func:`design_decay`
    ``InputBoundDesign``  alpha, eta, mu1, mu2 (b)       :func:`design_input_bound` (b jointly)
    ``NoiseDesign``     alpha, b                         :func:`design_noise`
    ``GainSpec``        K (alpha, eta, mu1, mu2, b)      :func:`gain_from_lyapunov` if alpha is
                                                         None, else :func:`verify_gain`
    ==================  ===============================  ==================================

    For ``GainSpec`` with a guarantee the result is returned even when ``certified`` is
    ``False``; the caller decides.

    Parameters
    ----------
    spec : Design
        The robot's design table, validated (:func:`platoon.protocol.scenario.parse_design`).
    delta_e : float or None
        ``Δ_e = max ‖δ‖²`` of the scenario's noise (``≥ 0``), for the noise bound; None
        computes no bound.

    Returns
    -------
    GainResult
        The result of the dispatched function.

    Raises
    ------
    DesignError
        Any error of the design itself (:class:`InfeasibleDesignError` for infeasible LMIs).
    TypeError
        ``spec`` is not a design model.
    """
    delta = None if delta_e is None else _check_positive("delta_e", delta_e, allow_zero=True)
    if isinstance(spec, DecayDesign):
        return design_decay(spec.alpha, margin=spec.margin)
    if isinstance(spec, InputBoundDesign):
        return design_input_bound(
            spec.alpha, spec.eta, spec.mu1, spec.mu2, b=spec.b, delta_e=delta, margin=spec.margin
        )
    if isinstance(spec, NoiseDesign):
        return design_noise(spec.alpha, spec.b, delta_e=delta, margin=spec.margin)
    if isinstance(spec, GainSpec):
        if spec.alpha is None:  # the schema admits no guarantee without alpha
            return gain_from_lyapunov(spec.K)
        return verify_gain(
            spec.K,
            alpha=spec.alpha,
            eta=spec.eta,
            mu1=spec.mu1,
            mu2=spec.mu2,
            b=spec.b,
            delta_e=delta,
            margin=spec.margin,
        )
    raise TypeError(f"not a design spec: {type(spec).__name__}")


def robust_term_allowance(P: Any, sigma: float, rho: float, delta_e: float) -> float:
    r"""Worst-case contribution ``γ`` of the follower's robust term to ``V̇`` (our addition).

    For a follower, ``V = eᵀPe`` also receives ``2wᵀ(−s − σ·w̃/max(‖w̃‖, ρ))`` with
    ``w = BᵀPe``, ``w̃ = BᵀP(e + δ)`` and ``‖s‖ ≤ σ`` (Assumption 2). With
    ``c = ‖BᵀP‖₂·√Δ_e ≥ ‖BᵀPδ‖`` this term is at most

    .. math::
        \gamma = \max\Bigl(4\sigma c,\; \frac{\sigma(\rho + c)^2}{2\rho}\Bigr)

    (``4σc`` outside the boundary layer, ``σ(ρ+c)²/(2ρ)`` inside it), so that
    ``V̇ ≤ −αV + b δᵀPδ + γ`` wherever the noise LMI holds. The paper's Remark 2 states a
    follower bound without this term; theory.md §4 leaves it open. ``γ = 0`` when
    ``σ = 0`` (the law is then the leader's linear law). Derivation: docs/theory-notes.md.

    Parameters
    ----------
    P : array_like, shape (4, 4)
        Lyapunov matrix of the design.
    sigma : float
        Assumed bound on the predecessor's acceleration, ≥ 0.
    rho : float
        Boundary-layer width, > 0.
    delta_e : float
        ``Δ_e = max ‖δ‖²``, ≥ 0.

    Returns
    -------
    float
        ``γ ≥ 0``.
    """
    P_mat = as_matrix(P, (4, 4), "P")
    _check_positive("sigma", sigma, allow_zero=True)
    _check_positive("rho", rho)
    _check_positive("delta_e", delta_e, allow_zero=True)
    if sigma == 0.0:
        return 0.0
    c = float(np.linalg.norm(B.T @ P_mat, 2)) * float(np.sqrt(delta_e))
    return float(robust_term_allowance_at(sigma, rho, c))


def robust_term_allowance_at(sigma: float, rho: float, c: Any) -> Any:
    r"""``γ = max(4σc, σ(ρ + c)²/(2ρ))`` for a given ``c ≥ ‖BᵀPδ‖`` (scalar or array).

    The formula of :func:`robust_term_allowance`, for callers that bound ``c`` step by step
    (the verdict's sampled-data error, :mod:`platoon.tools.verdict.bounds`).

    Parameters
    ----------
    sigma : float
        Assumed bound on the predecessor's acceleration, ≥ 0.
    rho : float
        Boundary-layer width, > 0.
    c : float or array_like
        Bound on ``‖BᵀPδ‖``, ≥ 0.

    Returns
    -------
    float or ndarray
        ``γ``, of the shape of ``c``.
    """
    c = np.asarray(c, dtype=np.float64)
    return np.maximum(4.0 * sigma * c, sigma * (rho + c) ** 2 / (2.0 * rho))


def follower_noise_bound(
    P: Any, alpha: float, b: float, delta_e: float, sigma: float, rho: float
) -> float:
    r"""Steady-state error bound of a follower running law (22) under measurement noise.

    From ``V̇ ≤ −αV + b δᵀPδ + γ`` (see :func:`robust_term_allowance`) and Lemma 1,

    .. math::
        \|e(\infty)\|^2 \le \frac{b\,\lambda_{max}(P)\,\Delta_e + \gamma}{\alpha\,\lambda_{min}(P)}

    which reduces to theory.md §3's ``(b/α) κ(R) Δ_e`` when ``σ = 0``. It holds only while
    Assumption 2 does (``‖s‖ ≤ σ`` for the predecessor).

    Parameters
    ----------
    P : array_like, shape (4, 4)
        Lyapunov matrix that certifies the noise LMI for ``alpha`` and ``b``.
    alpha, b : float
        Parameters of the certified noise LMI, > 0.
    delta_e : float
        ``Δ_e = max ‖δ‖²``.
    sigma, rho : float
        The follower's robust-term parameters.

    Returns
    -------
    float
        The bound on ``‖e(∞)‖``.
    """
    P_mat = as_matrix(P, (4, 4), "P")
    alpha = _check_positive("alpha", alpha)
    b = _check_positive("b", b)
    eigs = np.linalg.eigvalsh(P_mat)
    gamma = robust_term_allowance(P_mat, sigma, rho, delta_e)
    return float(np.sqrt((b * eigs[-1] * delta_e + gamma) / (alpha * eigs[0])))
