r"""String stability as a certificate: the predecessor-to-follower error gain of each link.

For each follower ``i`` with predecessor ``j`` the certificate is the peak over frequency
of ``|H(e^{jω dt})|``, the discrete-time transfer function from ``j``'s position error to
``i``'s, per axis, of the certified closed loop (docs/theory-notes.md §15):

- the plant is the double integrator ``p̈ = u`` sampled with its zero-order hold,
  ``G_p(z) = dt²(z+1)/(2(z−1)²)`` (python-control's ``sample_system``), with the delay of
  ``d`` ticks the scenario's ``cmd`` link faults put between a command and its
  application (``z^{−d}``, the largest delay a ``delay`` fault of that robot states);
- the law, per axis, is linear in the error: ``u = C(z)e`` with
  ``C = k_p + k_v·2(z−1)/(dt(z+1))`` (a robot's velocity error is its position error's
  image under ``G_v/G_p``, since both come from the same held input), where law (22)'s
  robust term is taken inside its boundary layer, ``K − (σ/ρ)BᵀP``: its small-signal gain,
  which holds at the noise floor;
- the paper's law (22) then gives ``H = −z^{−d_j}G_pC_j / (1 − z^{−d_i}G_pC_i)`` (for a
  predecessor whose command is ``C_j e_j``, the leader's or a paper follower's: the leader's
  ``a_r`` is outside the loop); the string-stable law adds ``u_j`` and gives
  ``(1 − z^{−d_i}G_pC_i) E_i = G_p(z^{−d_i} − z^{−d_j}) U_j``, so ``H = 0`` when the two
  delays are equal: the link is decoupled from its predecessor's error.

The peak is searched on a frequency grid and refined (:func:`peak_gain`); python-control's
``norm(H, p="inf")`` agrees, but cannot take a delay's poles at ``z = 0`` without Slycot.
The string-stable law claims a peak
``≤ 1`` on every link, and a link above 1 is FAILED (``string_certificate``); the paper's
law claims nothing and is reported. The same gain is estimated from the run
(:func:`measured_gain`): Welch's cross-spectral estimate ``P_ji/P_jj`` of the two errors,
at the frequencies below a few times the loop's natural frequency where their coherence is
at least :data:`COHERENCE_MIN`; ``None`` where none is (a follower whose error is its own
noise, not its predecessor's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from platoon.protocol.constants import LAW_PAPER, LAW_STRING_STABLE
from platoon.protocol.faults import DelayFault
from platoon.protocol.scenario import Robot, Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict.records import Check
from platoon.tools.verdict.status import FAILED, NOT_EVALUATED, PASSED

__all__ = [
    "BAND_FACTOR",
    "COHERENCE_MIN",
    "LinkGain",
    "link_gains",
    "link_transfer",
    "measured_gain",
    "peak_gain",
    "string_checks",
]

#: Frequencies at which the two errors' coherence is below this are not used in the
#: estimate from the run: there the follower's error is not driven by its predecessor's.
COHERENCE_MIN = 0.5
#: Frequencies of the grid the peak gain is searched on.
_GRID = 4000
#: The estimate is read below this many times the follower's natural frequency.
BAND_FACTOR = 4.0
#: Welch segment length, in ticks (at dt = 0.01 s: 20.48 s, 0.05 Hz resolution).
_SEGMENT = 2048


@dataclass(frozen=True)
class LinkGain:
    """One link's string gain, certified and measured.

    Attributes
    ----------
    robot, follows : str
        The follower and its predecessor.
    law : str or None
        The law the follower is held to.
    peak : float or None
        ``max_ω |H(e^{jω dt})|`` over both axes of the certified closed loop (``None``: no
        model for this link, ``note`` says why).
    frequency : float or None
        Where it peaks, rad/s.
    measured : float or None
        The estimate from the run at its coherent frequencies (``None``: none coherent).
    measured_frequency : float or None
        Where the estimate peaks, rad/s.
    delay : int
        The ``cmd`` delay of the follower in ticks.
    note : str
        How the peak was obtained, or why not.
    """

    robot: str
    follows: str
    law: str | None
    peak: float | None
    frequency: float | None
    measured: float | None
    measured_frequency: float | None
    delay: int
    note: str


def _delay_ticks(scenario: Scenario, robot_id: str) -> int:
    """The largest ``cmd`` delay a ``delay`` fault puts on the robot's link, in ticks."""
    dt = scenario.sim.dt
    d = [
        math.ceil((f.delay + f.jitter) / dt - 1e-9)
        for f in scenario.faults
        if isinstance(f, DelayFault) and f.link == "cmd" and f.robot in (robot_id, "*")
    ]
    return max(d, default=0)


def _regimes(robot: Robot, K: np.ndarray, P: np.ndarray, law: str | None) -> list[np.ndarray]:
    """The law's linear regimes: ``K`` (outside the boundary layer the robust term is a
    push of fixed size, no gain) and ``K − (σ/ρ)BᵀP`` inside it (a follower with σ > 0)."""
    gain = np.array(K, dtype=np.float64)
    if robot.is_leader or robot.sigma == 0.0 or law not in (LAW_PAPER, LAW_STRING_STABLE):
        return [gain]
    inside = gain - (robot.sigma / robot.rho) * np.asarray(P, dtype=np.float64)[2:4, :]
    return [gain, inside]


def _axes(gain: np.ndarray) -> list[tuple[float, float]]:
    """``(k_p, k_v)`` of each axis (the designs' gains act on each axis alone)."""
    return [(float(gain[a, a]), float(gain[a, a + 2])) for a in (0, 1)]


def peak_gain(H: object, dt: float) -> tuple[float, float]:
    """``max_ω |H(e^{jω dt})|`` over ``0 < ω ≤ π/dt`` and where it is, rad/s.

    A log-spaced grid of :data:`_GRID` frequencies, then a bounded search on
    ``log ω`` between the best grid point's neighbours. python-control's
    ``norm(H, p="inf")`` gives the same number where it can compute it (it cannot, without
    Slycot, for a delay's poles at ``z = 0``), which tests/test_string_certificate.py checks.
    """
    from scipy.optimize import minimize_scalar

    top = math.log10(math.pi / dt)
    w = np.logspace(top - 6.0, top, _GRID)
    mag = np.abs(H(np.exp(1j * w * dt)))  # type: ignore[operator]
    if not np.all(np.isfinite(mag)):
        return math.inf, float(w[int(np.argmax(~np.isfinite(mag)))])
    m = int(np.argmax(mag))
    lo, hi = math.log10(w[max(m - 1, 0)]), math.log10(w[min(m + 1, w.size - 1)])
    if hi <= lo:
        return float(mag[m]), float(w[m])
    res = minimize_scalar(
        lambda x: -abs(H(np.exp(1j * (10.0**x) * dt))),  # type: ignore[operator]
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-10},
    )
    best = -float(res.fun)
    return (best, float(10.0**res.x)) if best > mag[m] else (float(mag[m]), float(w[m]))


def link_transfer(
    kp_j: float, kv_j: float, kp_i: float, kv_i: float, d_i: int, d_j: int, dt: float
) -> object:
    """``H = −z^{−d_j}G_pC_j / (1 − z^{−d_i}G_pC_i)`` of the paper's law on one axis.

    Built without cancelling poles numerically: ``G_p = n(z)/(z−1)²`` from python-control's
    ``sample_system`` has ``n ∝ z+1``, so ``G_pC = N(z)/D(z)`` with
    ``N = k_p n + k_v(2/dt)(z−1)n/(z+1)`` exact and ``D = (z−1)²``, and
    ``H = −z^{d_i−d_j}N_j / (z^{d_i}D − N_i)``. (``minreal`` on the product form leaves
    pole pairs just outside the unit circle for the paper's tiny §4.1 gains.)
    """
    import control  # ~1 s to import: only a run with followers pays for it, once

    Gp = control.sample_system(control.tf([1.0], [1.0, 0.0, 0.0]), dt, method="zoh")
    n = np.asarray(Gp.num[0][0], dtype=np.float64)
    D = np.asarray(Gp.den[0][0], dtype=np.float64)
    q, r = np.polydiv(n, [1.0, 1.0])  # n = q·(z + 1) for the ZOH double integrator
    if np.max(np.abs(r)) > 1e-9 * np.max(np.abs(n)):
        raise ValueError("the sampled double integrator's numerator is not a multiple of z+1")

    def N(kp: float, kv: float) -> np.ndarray:
        return np.polyadd(kp * n, kv * (2.0 / dt) * np.polymul(q, [1.0, -1.0]))

    char = np.polysub(np.polymul(D, [1.0] + [0.0] * d_i), N(kp_i, kv_i))
    num = -np.asarray(N(kp_j, kv_j))
    if d_i >= d_j:
        num = np.polymul(num, [1.0] + [0.0] * (d_i - d_j))
    else:
        char = np.polymul(char, [1.0] + [0.0] * (d_j - d_i))
    return control.tf(num, char, dt)


def _peak(
    kp_j: float, kv_j: float, kp_i: float, kv_i: float, d_i: int, d_j: int, dt: float
) -> tuple[float, float]:
    """The link's peak gain on one axis (``inf`` if its closed loop is unstable)."""
    import control

    H = link_transfer(kp_j, kv_j, kp_i, kv_i, d_i, d_j, dt)
    if np.any(np.abs(control.poles(H)) >= 1.0):
        return math.inf, 0.0
    return peak_gain(H, dt)


def _band(K: np.ndarray) -> float:
    """The band the estimate is read in, rad/s: :data:`BAND_FACTOR` times the follower's
    natural frequency ``√|k_p|``. Above it the errors are its own and its predecessor's
    noise, which reach it by paths other than the predecessor's error."""
    kp = float(np.max(np.abs(np.diag(np.asarray(K, dtype=np.float64)[:, :2]))))
    return BAND_FACTOR * math.sqrt(kp) if math.isfinite(kp) else 0.0


def measured_gain(
    e_j: np.ndarray, e_i: np.ndarray, dt: float, band: float
) -> tuple[float | None, float | None]:
    """Welch's estimate of the largest ``|P_ji/P_jj|`` below ``band`` (rad/s), where the
    coherence is ≥ :data:`COHERENCE_MIN`.

    ``e_j``, ``e_i``: the two errors' position components, shape (T+1, 2). Returns the
    peak over both axes and its frequency (rad/s), or ``(None, None)``.
    """
    from scipy.signal import coherence, csd, welch

    ok = ~(np.isnan(e_j).any(1) | np.isnan(e_i).any(1))
    n = int(np.count_nonzero(ok))
    if n < 2 * 64:
        return None, None
    seg = min(_SEGMENT, n // 4)
    best: tuple[float | None, float | None] = (None, None)
    for a in (0, 1):
        x, y = e_j[ok, a], e_i[ok, a]
        f, pxy = csd(x, y, fs=1.0 / dt, nperseg=seg)
        _, pxx = welch(x, fs=1.0 / dt, nperseg=seg)
        _, coh = coherence(x, y, fs=1.0 / dt, nperseg=seg)
        use = (coh >= COHERENCE_MIN) & (pxx > 0) & (f > 0) & (2 * math.pi * f <= band)
        if not np.any(use):
            continue
        gain = np.abs(pxy[use]) / pxx[use]
        m = int(np.argmax(gain))
        if best[0] is None or gain[m] > best[0]:
            best = (float(gain[m]), float(2 * math.pi * f[use][m]))
    return best


def link_gains(
    scenario: Scenario,
    traj: Trajectory,
    designs: Mapping[str, tuple[np.ndarray, np.ndarray, str | None]],
) -> list[LinkGain]:
    """Every follower's :class:`LinkGain`, in chain order.

    ``designs``: robot id → ``(K, P, law)`` as the verdict certified them.
    """
    dt = scenario.sim.dt
    out = []
    for rid in scenario.chain_order():
        robot = scenario.robot(rid)
        if robot.is_leader:
            continue
        pred = scenario.robot(robot.follows)  # type: ignore[arg-type]
        K_i, P_i, law = designs[rid]
        K_j, P_j, law_j = designs[pred.id]
        d_i, d_j = _delay_ticks(scenario, rid), _delay_ticks(scenario, pred.id)
        e_i = traj.error[:, traj.column(rid), :2]
        e_j = traj.error[:, traj.column(pred.id), :2]
        band = _band(K_i)
        measured, mfreq = measured_gain(e_j, e_i, dt, band)
        peak = freq = None
        if not (np.all(np.isfinite(K_i)) and np.all(np.isfinite(K_j))):
            note = "no model: a gain is unknown"
        elif law == LAW_STRING_STABLE:
            if d_i == d_j:
                peak, freq = 0.0, None
                note = (
                    "0: the predecessor's command is fed forward and applied with the same "
                    f"delay ({d_i} ticks), so the link does not see its predecessor's error"
                )
            else:
                note = (
                    f"no model: the delays differ ({d_i} and {d_j} ticks), so the link's error "
                    "depends on the predecessor's command, not on its error alone"
                )
        elif law == LAW_PAPER and (pred.is_leader or law_j == LAW_PAPER):
            pk = []
            reg_i, reg_j = _regimes(robot, K_i, P_i, law), _regimes(pred, K_j, P_j, law_j)
            # The same regime on both (a leader has one): both inside their layers near the
            # noise floor, both outside in large transients.
            for n, g_i in enumerate(reg_i):
                g_j = reg_j[min(n, len(reg_j) - 1)]
                for (kp_i, kv_i), (kp_j, kv_j) in zip(_axes(g_i), _axes(g_j), strict=True):
                    pk.append(_peak(kp_j, kv_j, kp_i, kv_i, d_i, d_j, dt))
            peak, freq = max(pk)
            note = (
                "law (22) in each of its linear regimes (both robots inside their boundary "
                "layers, both outside), sampled with its zero-order hold, delays "
                f"{d_i} and {d_j} ticks"
            )
        elif law == LAW_PAPER:
            note = "no model: the predecessor feeds its own predecessor's command forward"
        else:
            note = "no model: the follower runs its own law"
        out.append(LinkGain(rid, pred.id, law, peak, freq, measured, mfreq, d_i, note))
    return out


def string_checks(links: list[LinkGain], dt: float) -> list[Check]:
    """``string_certificate`` of every follower held to the string-stable law (peak ≤ 1)."""
    checks = []
    for g in links:
        if g.law != LAW_STRING_STABLE:
            continue
        if g.peak is None:
            checks.append(
                Check("string_certificate", g.robot, NOT_EVALUATED, None, 1.0, 0.0, g.note)
            )
            continue
        status = PASSED if g.peak <= 1.0 else FAILED
        measured = "none coherent" if g.measured is None else f"{g.measured:.3g}"
        note = (
            f"peak |H| from {g.follows}'s error to {g.robot}'s: {g.note}; from the run: {measured}"
        )
        checks.append(
            Check(
                "string_certificate",
                g.robot,
                status,
                g.peak,
                1.0,
                1.0,
                note,
                None if status == PASSED else 0.0,
            )
        )
    return checks
