r"""The verdict's own certification of a robot's design (docs/verdicts.md, "certificate").

A published certificate is never believed. From the published gain ``K`` and the claimed
parameters (:mod:`platoon.tools.verdict.claims`) the verdict checks each LMI the claim
contains with its own eigenvalue test, at ``R = P⁻¹`` and ``S = K R`` (theory.md §3):

==============  =================================================================
LMI             must be positive definite (margin: its smallest eigenvalue)
==============  =================================================================
``R_pos``       ``R``
``decay``       ``−(R Aᵀ + A R + Sᵀ Bᵀ + B S + α R)``            (eq. 10/23)
``input_bound`` ``[[η² R, Sᵀ], [S, I₂]]``                         (eq. 11/25)
``box``         ``R − 4 diag(μ₁², μ₁², μ₂², μ₂²)``                 (eq. 26)
``noise``       ``−[[R Aᵀ + A R + Sᵀ Bᵀ + B S + α R, B S], [Sᵀ Bᵀ, −b R]]``
==============  =================================================================

An LMI holds when its margin exceeds :data:`LMI_CHECK_TOLERANCE` (with ``R`` scaled to
``λmin(R) = 1`` when every claimed LMI is homogeneous in ``R``, so that a published ``P``
of any scale is judged alike). The ``P`` tested is the published one; a leader's law does
not use ``P``, so when the published one fails the verdict looks for one of its own (the
Lyapunov equation of ``A + BK + (α/2)I`` for a decay claim, the LMI search of
:func:`platoon.agents.lmi.verify_gain` otherwise) and tests it the same way. A follower's
law (22) uses ``P`` in its robust term, so its published ``P`` must certify.

A gain design that states no ``α`` is checked at the largest decay rate it certifies:
for a follower, the decay rate of its published ``P`` (closed form); for a leader, the
largest ``α`` (bisection) whose shifted Lyapunov ``P`` passes the test. Everything the
checks enforce (the decay rate, the noise bound) is derived here from these numbers; a
certificate that states other numbers than its own claim gives is FAILED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from platoon.agents.lmi import A as A_MATRIX
from platoon.agents.lmi import B as B_MATRIX
from platoon.agents.lmi import robust_term_allowance
from platoon.protocol.constants import LMI_CHECK_TOLERANCE
from platoon.protocol.scenario import Robot
from platoon.tools.verdict.claims import Claims, Published

__all__ = [
    "NOISE_BOUND_RTOL",
    "Certification",
    "certify",
    "decay_rate",
    "lmi_margins",
]

#: A published noise bound is its claim's own number when it agrees with the verdict's to
#: this relative tolerance (both are the same closed form, rounded differently).
NOISE_BOUND_RTOL = 1e-6
#: Bisection on the largest certified α stops at this relative width.
_ALPHA_RTOL = 1e-4
_I2 = np.eye(2)


def _sym(x: np.ndarray) -> np.ndarray:
    return 0.5 * (x + x.T)


def _lam_min(x: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(_sym(x))[0])


def lmi_margins(
    K: np.ndarray,
    P: np.ndarray,
    *,
    alpha: float,
    eta: float | None = None,
    mu1: float | None = None,
    mu2: float | None = None,
    b: float | None = None,
) -> dict[str, float]:
    """The smallest eigenvalue of each claimed LMI's matrix at ``R = P⁻¹``, ``S = K R``.

    ``R`` is scaled to ``λmin(R) = 1`` when no input bound is claimed (every LMI is then
    homogeneous in ``R``). A ``P`` that is not symmetric positive definite gives
    ``R_pos = −inf``.
    """
    if not np.all(np.isfinite(P)) or not np.allclose(P, P.T, rtol=1e-9, atol=0.0):
        return {"R_pos": -math.inf}
    eig = np.linalg.eigvalsh(_sym(P))
    if eig[0] <= 0.0:
        return {"R_pos": -math.inf}
    R = _sym(np.linalg.inv(_sym(P)))
    homogeneous = eta is None
    if homogeneous:
        R = R / float(np.linalg.eigvalsh(R)[0])
    S = K @ R
    decay = R @ A_MATRIX.T + A_MATRIX @ R + S.T @ B_MATRIX.T + B_MATRIX @ S + alpha * R
    out = {"R_pos": _lam_min(R), "decay": _lam_min(-decay)}
    if eta is not None and mu1 is not None and mu2 is not None:
        out["input_bound"] = _lam_min(np.block([[eta**2 * R, S.T], [S, _I2]]))
        out["box"] = _lam_min(R - 4.0 * np.diag([mu1**2, mu1**2, mu2**2, mu2**2]))
    if b is not None:
        out["noise"] = _lam_min(-np.block([[decay, B_MATRIX @ S], [S.T @ B_MATRIX.T, -b * R]]))
    return out


def decay_rate(K: np.ndarray, P: np.ndarray) -> float:
    """The largest ``α`` with ``A_clᵀP + P A_cl + αP ⪯ 0``.

    That is ``−λmax(P^{-1/2}(A_clᵀP + PA_cl)P^{-1/2})``.

    ``−inf`` when ``P`` is not positive definite.
    """
    if not np.all(np.isfinite(P)):
        return -math.inf
    eig, vec = np.linalg.eigh(_sym(P))
    if eig[0] <= 0.0:
        return -math.inf
    half_inv = vec @ np.diag(eig**-0.5) @ vec.T
    a_cl = A_MATRIX + B_MATRIX @ K
    lyap = a_cl.T @ P + P @ a_cl
    return -float(np.linalg.eigvalsh(_sym(half_inv @ lyap @ half_inv))[-1])


def _shifted_lyapunov(K: np.ndarray, alpha: float) -> np.ndarray | None:
    """``P`` with ``(A_cl + (α/2)I)ᵀP + P(A_cl + (α/2)I) = −I``, or None if none is SPD."""
    from scipy.linalg import solve_continuous_lyapunov

    shifted = A_MATRIX + B_MATRIX @ K + 0.5 * alpha * np.eye(4)
    if float(np.max(np.linalg.eigvals(shifted).real)) >= 0.0:
        return None
    P = _sym(solve_continuous_lyapunov(shifted.T, -np.eye(4)))
    return P if np.all(np.isfinite(P)) and float(np.linalg.eigvalsh(P)[0]) > 0.0 else None


def _passes(margins: dict[str, float]) -> bool:
    return all(m > LMI_CHECK_TOLERANCE for m in margins.values())


def _largest_alpha(K: np.ndarray) -> tuple[float, np.ndarray] | None:
    """The largest ``α`` whose shifted Lyapunov ``P`` passes :func:`lmi_margins` (bisection)."""
    abscissa = float(np.max(np.linalg.eigvals(A_MATRIX + B_MATRIX @ K).real))
    if abscissa >= 0.0:
        return None
    lo, hi = 0.0, -2.0 * abscissa
    best: tuple[float, np.ndarray] | None = None
    while hi - lo > _ALPHA_RTOL * hi:
        mid = 0.5 * (lo + hi)
        P = _shifted_lyapunov(K, mid)
        if P is not None and _passes(lmi_margins(K, P, alpha=mid)):
            lo, best = mid, (mid, P)
        else:
            hi = mid
    return best


def _largest_alpha_with(K: np.ndarray, P: np.ndarray) -> float | None:
    """The largest ``α`` that ``P`` certifies by :func:`lmi_margins` (bisection below the
    closed-form :func:`decay_rate`, where the decay LMI's margin is 0)."""
    rate = decay_rate(K, P)
    if not rate > 0.0:
        return None
    lo, hi = 0.0, rate
    while hi - lo > _ALPHA_RTOL * rate:
        mid = 0.5 * (lo + hi)
        if _passes(lmi_margins(K, P, alpha=mid)):
            lo = mid
        else:
            hi = mid
    return lo if lo > 0.0 else None


def _searched_p(K: np.ndarray, claims: Claims) -> np.ndarray | None:
    """A ``P`` of the verdict's own for a leader's claim (decay: closed form; else an SDP)."""
    if claims.eta is None and claims.b is None:
        assert claims.alpha is not None
        return _shifted_lyapunov(K, claims.alpha)
    from platoon.agents.lmi import verify_gain
    from platoon.protocol.errors import DesignError

    try:
        found = verify_gain(
            K, alpha=claims.alpha, eta=claims.eta, mu1=claims.mu1, mu2=claims.mu2, b=claims.b
        )
    except DesignError:
        return None
    return np.array(found.P) if found.certificate.p_source == "lmi" else None


def _fmt(margins: dict[str, float]) -> str:
    return ", ".join(f"{name} {m:.3g}" for name, m in margins.items())


@dataclass(frozen=True)
class Certification:
    """The verdict's certification of one robot's design.

    Attributes
    ----------
    ok : bool
        Every claimed LMI holds (by :func:`lmi_margins`) and the published certificate
        states no other numbers than the claim's.
    claims_anything : bool
        Something was claimed (or is derived): ``False`` means NOT VERIFIED, not FAILED.
    alpha, eta, mu1, mu2, b : float or None
        What is certified: the checks enforce these.
    P : ndarray
        The Lyapunov matrix the bounds use (the published one, or the verdict's own).
    p_source : str
        ``"published"`` or how the verdict found its own.
    margins : dict
        The margin of each LMI tested, at ``P``.
    noise_bound : float or None
        The steady-state bound derived from these numbers (theory.md §3, theory-notes §5),
        with the sensors' ``Δe``; None without ``b``.
    failures : tuple of str
        Every reason the certification failed, one sentence each.
    note : str
        One line: what was certified, with which ``P`` and margins.
    """

    ok: bool
    claims_anything: bool
    alpha: float | None
    eta: float | None
    mu1: float | None
    mu2: float | None
    b: float | None
    P: np.ndarray
    p_source: str
    margins: dict[str, float] = field(default_factory=dict)
    noise_bound: float | None = None
    failures: tuple[str, ...] = ()
    note: str = ""


def _lies(claims: Claims, published: Published, robot: Robot) -> list[str]:
    """Where a certificate states other numbers than the scenario's design it ran."""
    out = []
    if claims.pinned_K is not None and not np.array_equal(published.K, claims.pinned_K):
        out.append(
            f"it publishes K = {published.K.tolist()}, not the scenario's pinned "
            f"K = {claims.pinned_K.tolist()}"
        )
    if claims.source != "scenario":
        return out
    for name, claimed in claims.parameters().items():
        said = published.numbers.get(name)
        if said is not None and said != claimed:
            out.append(
                f"its certificate says {name} = {said:g}, "
                f"the scenario's design {name} = {claimed:g}"
            )
    return out


def _noise_bound(
    P: np.ndarray, alpha: float, b: float, delta_e: float, sigma: float, rho: float
) -> float:
    """``√((b λmax(P) Δe + γ)/(α λmin(P)))`` (theory.md §3; theory-notes §5 for ``γ``)."""
    eig = np.linalg.eigvalsh(P)
    gamma = robust_term_allowance(P, sigma, rho, delta_e) if sigma > 0.0 else 0.0
    return math.sqrt((b * float(eig[-1]) * delta_e + gamma) / (alpha * float(eig[0])))


def certify(claims: Claims, published: Published, robot: Robot, delta_e: float) -> Certification:
    """Certify robot ``robot``'s published design against its claims, independently.

    Parameters
    ----------
    claims : Claims
        What is claimed (:func:`platoon.tools.verdict.claims.claims_of`).
    published : Published
        What the agent published.
    robot : Robot
        Its scenario entry (``σ``, ``ρ`` for a follower's noise bound).
    delta_e : float
        The sensors' ``Δe``.
    """
    nan = np.full((4, 4), np.nan)
    if not claims.claims_anything:
        return Certification(
            False,
            False,
            None,
            None,
            None,
            None,
            None,
            nan,
            "none",
            note="no decay rate alpha is claimed",
        )
    failures = list(_lies(claims, published, robot))
    if published.problem:
        failures.append(published.problem)
        return Certification(
            False,
            True,
            claims.alpha,
            claims.eta,
            claims.mu1,
            claims.mu2,
            claims.b,
            nan,
            "none",
            failures=tuple(failures),
            note="; ".join(failures),
        )
    K, P = published.K, published.P
    alpha, p_source = claims.alpha, "published"
    if alpha is None:  # a gain design without alpha: the largest it certifies
        if robot.is_leader:
            found = _largest_alpha(K)
            if found is not None:
                alpha, P = found
                p_source = "the Lyapunov equation of A+BK+(alpha/2)I"
        else:
            alpha = _largest_alpha_with(K, P)
        if alpha is None:
            eig = np.linalg.eigvals(A_MATRIX + B_MATRIX @ K)
            failures.append(
                "the gain certifies no decay rate: A+BK has eigenvalues "
                + ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in eig[::2])
                + ("" if robot.is_leader else " with its published P")
            )
            return Certification(
                False,
                True,
                None,
                None,
                None,
                None,
                None,
                nan,
                "none",
                failures=tuple(failures),
                note="; ".join(failures),
            )
    params = {
        "alpha": alpha,
        "eta": claims.eta,
        "mu1": claims.mu1,
        "mu2": claims.mu2,
        "b": claims.b,
    }
    margins = lmi_margins(K, P, **params)
    if not _passes(margins) and robot.is_leader and p_source == "published":
        own = _searched_p(K, claims)
        if own is not None:
            own_margins = lmi_margins(K, own, **params)
            if _passes(own_margins):
                P, margins, p_source = own, own_margins, "the verdict's own search"
    what = ", ".join(f"{n} = {v:g}" for n, v in params.items() if v is not None)
    which = "the published P" + (
        ", nor with any P the verdict could find" if robot.is_leader else ""
    )
    if not _passes(margins):
        worst = min(margins, key=lambda n: margins[n])
        failures.append(
            f"K does not certify {what} with {which}: "
            f"the {worst} LMI's margin is {margins[worst]:.3g} (needs > {LMI_CHECK_TOLERANCE:g})"
        )
    noise = None
    if claims.b is not None and not failures:
        noise = _noise_bound(P, alpha, claims.b, delta_e, robot.sigma, robot.rho)
        said = published.numbers.get("noise_bound")
        if said is not None and not math.isclose(said, noise, rel_tol=NOISE_BOUND_RTOL):
            failures.append(
                f"its certificate's noise_bound {said:.6g} is not its claim's {noise:.6g}"
            )
    note = (
        f"K certifies {what} with "
        f"{'its published P' if p_source == 'published' else 'P from ' + p_source}"
        f" (margins: {_fmt(margins)})"
    )
    if failures:
        note = "; ".join(failures)
    return Certification(
        ok=not failures,
        claims_anything=True,
        alpha=alpha,
        eta=claims.eta,
        mu1=claims.mu1,
        mu2=claims.mu2,
        b=claims.b,
        P=P,
        p_source=p_source,
        margins=margins,
        noise_bound=noise,
        failures=tuple(failures),
        note=note,
    )
