r"""The comparison bounds on ``V = eᵀPe`` that a certified design gives (theory-notes §12).

On a window where the hypotheses hold (:mod:`platoon.tools.verdict.hypotheses`), every
certified design gives, step by step,

.. math:: \dot V \le -\alpha V + 2 g_k \sqrt{V} + c_k \qquad (t_k \le t < t_{k+1})

with (theory.md §3–§4; docs/theory-notes.md §5, §6 and §12 for the derivations):

- **Measurement error** ``δ'``: the sensors' ``δ`` (``max ‖δ‖² = Δe``) plus the
  *sampled-data error* ``e_k − e(t)``: the world holds over the step the command computed
  from tick ``k``'s measurement, which is the theorem's law evaluated with the measurement
  error ``δ_k + (e_k − e(t))``. Its size is at most ``dt·max ‖ė‖`` over the step, with
  ``ė`` from the error dynamics themselves: ``ė_p = e_v + φ_p`` and ``ė_v`` the robot's
  applied Cartesian acceleration less ``a_r`` (a follower: less its predecessor's, and
  ``d̈`` with feed-forward) at the step's start, widened by the held-input drift below
  (``‖e_v‖`` over the step is at most its start value plus ``dt`` times that rate); so
  ``√Δe'_k = √Δe + dt·‖ė‖_k``. It is computed from the applied
  commands and states, never from differences of the error itself, so an error that jumps
  (a bug) does not widen its own allowance.
- A design with ``b`` (the noise LMI, Lemma 1 with ``Q = P``): ``c_k ∋ b·λmax(P)·Δe'_k``.
  Without ``b``: the cross term ``2eᵀPBKδ'`` gives ``g_k ∋ ‖P^{1/2}BK‖₂·√Δe'_k``.
- A follower with ``σ > 0``: the robust term's allowance
  ``γ_k = max(4σc, σ(ρ + c)²/(2ρ))``, ``c = ‖BᵀP‖₂·√Δe'_k``
  (:func:`platoon.agents.lmi.robust_term_allowance`), in ``c_k``.
- A follower whose offset moves without feed-forward: ``‖P^{1/2}φ‖``, ``φ = [−ḋ, 0, 0]``
  (eq. (21)), in ``g_k``, bounded on the step by its larger end value (``‖ḋ‖`` is monotone
  for the offsets there are).
- **Held-input drift**: the robot's Cartesian acceleration ``M(θ, v)·(a, ω)`` rotates over
  the step while ``(a, ω)`` is held, and so does a follower's predecessor's; a leader's
  ``a_r`` (a feed-forward follower's ``d̈``) moves. Their largest changes over the step,
  times ``‖P^{1/2}B‖₂``, are in ``g_k``. They are bounded over the whole step, not measured
  at its ends: with ``θ(τ) = θ_k + ωτ`` and ``v(τ) = v_k + aτ`` (exact for a held input),
  ``‖M(θ(τ), v(τ))(a, ω) − M(θ_k, v_k)(a, ω)‖ ≤ |ω|τ‖(a, v_kω)‖ + |aω|τ``, and
  ``‖a_r(t) − a_r(t_k)‖ ≤ (t − t_k)·sup‖d³p_r/dt³‖`` (each reference's ``jerk_bound``).
- **Integration error**: the world integrates with RK4, which for a held input is
  Simpson's rule on ``∫(v + aτ)(cos, sin)(θ + ωτ)dτ``; its error on a step is at most
  ``√2·dt⁵/2880·(|v|max ω⁴ + 4|a||ω|³)`` per robot (a follower adds its predecessor's).
  The recorded state is the exact flow's plus that, so ``√V`` may jump by
  ``√λmax(P)`` times it at each step (``jump``).

What follows from it:

1. **Comparison.** ``√V(t) ≤ s(t) + √z(t)`` with ``ṡ = −(α/2)s + g``, ``s(t₀) = √V(t₀)``
   and ``ż = −αz + c``, ``z(t₀) = 0`` (:meth:`LyapunovModel.comparison`, over a window;
   :meth:`LyapunovModel.step`, over one step), ``s`` raised by each step's ``jump``; where
   ``g = 0`` the exact ``V(t) ≤ e^{−α(t−t₀)}V(t₀) + z(t)`` is used too (with the jumps).
2. **Invariant level sets.** Over step ``k``, ``√V ≤ x`` is invariant for every
   ``x ≥ x*_k = (g_k + √(g_k² + αc_k))/α`` (:meth:`LyapunovModel.invariant`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from platoon.agents.lmi import B as B_MATRIX
from platoon.agents.lmi import robust_term_allowance, robust_term_allowance_at
from platoon.agents.offsets import make_offset
from platoon.agents.references import make_reference
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict.hypotheses import Window, norms

__all__ = ["ERROR_RESOLUTION", "LyapunovModel", "lyapunov_model"]

#: Smallest error norm, m, that float64 resolves on positions of up to ~1e3 m (their
#: spacing there is ~1e-13 m): comparisons below it are round-off, not dynamics.
ERROR_RESOLUTION = 1e-12


def _coefficients(alpha: float, dt: float) -> tuple[float, float, float, float]:
    """``(a_s, a_z, gain_s, gain_z)`` of the exact one-step solutions of the comparison ODEs.

    ``s' = −(α/2)s + g`` gives ``s_{k+1} = a_s·s_k + gain_s·g_k``; ``z' = −αz + c`` gives
    ``z_{k+1} = a_z·z_k + gain_z·c_k`` (``g``, ``c`` held over the step).
    """
    half = 0.5 * alpha
    a_s, a_z = math.exp(-half * dt), math.exp(-alpha * dt)
    return a_s, a_z, (1.0 - a_s) / half, (1.0 - a_z) / alpha


@dataclass(frozen=True)
class LyapunovModel:
    """``V̇ ≤ −αV + 2g_k√V + c_k`` for one robot, and what follows from it.

    Attributes
    ----------
    P : ndarray, shape (4, 4)
        The Lyapunov matrix the verdict certified (:mod:`platoon.tools.verdict.certify`).
    alpha : float
        Certified decay rate of ``V``.
    c : ndarray, shape (T,)
        Constant term on each step.
    g : ndarray, shape (T,)
        Upper bound of the ``√V`` coefficient on each step.
    c_sensors : float
        The constant term of the sensors' noise alone (no sampled-data error): the one the
        certified noise bound is computed from.
    lam_min, lam_max : float
        Extreme eigenvalues of ``P``.
    terms : tuple of str
        What ``c`` and ``g`` contain, for the checks' notes.
    feedforward : ndarray, shape (T+1, 2), or None
        What the law adds to ``u`` besides its feedback and robust term, per tick: the
        leader's ``a_r``, a feed-forward follower's ``d̈``; ``None`` for neither.
    jump : ndarray, shape (T,), or None
        How far the recorded ``√V(t_{k+1})`` may lie above the exact flow's: the plant's
        integration error over step ``k`` times ``√λmax(P)``; ``None``: none.
    """

    P: np.ndarray
    alpha: float
    c: np.ndarray
    g: np.ndarray
    c_sensors: float
    lam_min: float
    lam_max: float
    terms: tuple[str, ...]
    feedforward: np.ndarray | None = None
    jump: np.ndarray | None = None

    def V(self, err: np.ndarray) -> np.ndarray:
        """``eᵀPe`` of each row of ``err``."""
        return np.einsum("ki,ij,kj->k", err, self.P, err)

    @property
    def root_floor(self) -> float:
        """``√V`` of an error at the resolution of float64 (:data:`ERROR_RESOLUTION`).

        An error known to ``±ERROR_RESOLUTION`` in norm has ``√V`` known to
        ``±√λmax·ERROR_RESOLUTION``, whatever its size: a bound on ``V`` is widened in
        ``√V``, not by this amount squared (which covers only errors near zero).
        """
        return math.sqrt(self.lam_max) * ERROR_RESOLUTION

    def _jumps(self, k: np.ndarray | slice) -> np.ndarray | float:
        return 0.0 if self.jump is None else self.jump[k]

    def comparison(self, window: Window, v0: float, dt: float) -> np.ndarray:
        """Upper bound on ``V`` at the window's states ``start … end``, from ``V(start) = v0``."""
        n = window.steps
        g = self.g[window.start : window.end]
        c = self.c[window.start : window.end]
        jump = np.broadcast_to(self._jumps(slice(window.start, window.end)), (n,))
        a_s, a_z, gain_s, gain_z = _coefficients(self.alpha, dt)
        s = np.empty(n + 1)
        z = np.empty(n + 1)
        s[0], z[0] = math.sqrt(max(v0, 0.0)), 0.0
        for m in range(n):  # exact solutions over each step with g, c held at their bounds
            s[m + 1] = a_s * s[m] + gain_s * g[m] + jump[m]
            z[m + 1] = a_z * z[m] + gain_z * c[m]
        y = (s + np.sqrt(z)) ** 2
        if not np.any(g):
            # V(t) <= e^{-a t}V0 + z in sqrt(V): every jump decays with the flow after it.
            lin = np.empty(n + 1)
            lin[0] = 0.0
            for m in range(n):
                lin[m + 1] = a_s * lin[m] + jump[m]
            decay = np.exp(-self.alpha * dt * np.arange(n + 1))
            y = np.minimum(y, (np.sqrt(decay * v0 + z) + lin) ** 2)
        return y

    def step(self, k: np.ndarray | slice, root_v: np.ndarray | float, dt: float) -> np.ndarray:
        """``φ_k(x)``: the bound on ``√V(t_{k+1})`` given ``√V(t_k) ≤ x``, over steps ``k``.

        The comparison over one step: ``a·x + (1 − a)·2g_k/α + √((1 − e^{−α dt})c_k/α)``
        with ``a = e^{−α dt/2}``; where ``g_k = 0`` the exact linear form
        ``√(e^{−α dt}x² + (1 − e^{−α dt})c_k/α)``, which is smaller, is used; plus the
        step's ``jump``.
        """
        a_s, a_z, gain_s, gain_z = _coefficients(self.alpha, dt)
        g, c = self.g[k], self.c[k]
        x = np.asarray(root_v, dtype=np.float64)
        w_form = a_s * x + gain_s * g + np.sqrt(gain_z * c)
        linear = np.sqrt(a_z * x * x + gain_z * c)
        return np.where(g == 0.0, np.minimum(w_form, linear), w_form) + self._jumps(k)

    def carry(
        self, start: int, end: int, x0: float, dt: float, root: np.ndarray | None = None
    ) -> np.ndarray:
        """A bound on ``√V`` at states ``start+1 … end`` from ``√V(t_start) ≤ x0``.

        ``R_{k+1} = min(φ_k(R_k), max(R_k, x*_k)) + jump_k``: the one-step comparison, or
        the invariance of ``√V ≤ R_k`` over a step where ``R_k ≥ x*_k`` (and of
        ``√V ≤ x*_k`` otherwise), whichever is smaller. Composing the one-step comparison
        alone would lose ``√((1 − e^{−α dt})c/α)`` at every step. With ``root`` (``√V`` at
        the states ``start … end−1``), a state inside a smaller invariant set,
        ``root_k ≤ x*_k < R_k``, restarts the bound there: ``R_k = x*_k``.
        """
        a_s, a_z, gain_s, gain_z = _coefficients(self.alpha, dt)
        g = self.g[start:end]
        c = self.c[start:end]
        add = (gain_s * g + np.sqrt(gain_z * c)).tolist()
        cz = (gain_z * c).tolist()
        zero = (g == 0.0).tolist()
        xs = self.invariant(slice(start, end)).tolist()
        jumps = np.broadcast_to(self._jumps(slice(start, end)), (end - start,)).tolist()
        data = None if root is None else root.tolist()
        out = []
        r = x0
        for k in range(end - start):  # a recursion: floats, not numpy scalars, for speed
            if data is not None and data[k] <= xs[k] < r:
                r = xs[k]
            step = a_s * r + add[k]
            if zero[k]:
                step = min(step, math.sqrt(a_z * r * r + cz[k]))
            r = min(step, max(r, xs[k])) + jumps[k]
            out.append(r)
        return np.array(out)

    def invariant(self, k: np.ndarray | slice) -> np.ndarray:
        """``x*_k = (g_k + √(g_k² + αc_k))/α``: ``√V ≤ x`` is invariant over step k iff x ≥ x*_k."""
        g, c = self.g[k], self.c[k]
        return (g + np.sqrt(g * g + self.alpha * c)) / self.alpha


def _rotation(traj: Trajectory, col: int) -> np.ndarray:
    """A bound on ``‖M(θ(τ), v(τ))c_k − M(θ_k, v_k)c_k‖`` over step k: the held command's drift.

    With ``(a, ω)`` held, ``M(θ, v)(a, ω) = R(θ)(a, vω)`` and ``θ``, ``v`` move linearly, so
    the change after ``τ ≤ dt`` is ``R(ωτ)(a, v_kω + aωτ) − (a, v_kω)``, whose norm is at
    most ``2|sin(ωτ/2)|‖(a, v_kω)‖ + |aω|τ ≤ dt(|ω|‖(a, v_kω)‖ + |aω|)``.
    """
    a, w = traj.cmd[:, col, 0], traj.cmd[:, col, 1]
    v = traj.state[:-1, col, 3]
    dt = float(traj.t[1] - traj.t[0]) if traj.t.size > 1 else 0.0
    return dt * (np.abs(w) * np.hypot(a, v * w) + np.abs(a * w))


def _integration_error(traj: Trajectory, col: int) -> np.ndarray:
    """A bound on the world's RK4 position error over each step of robot ``col``.

    RK4 on the unicycle with a held input is Simpson's rule on
    ``f(τ) = (v + aτ)(cos, sin)(θ + ωτ)``, whose error is at most ``dt⁵/2880·max|f⁗|``
    per component, with ``|f⁗| ≤ |v|max ω⁴ + 4|a||ω|³`` (θ and v are integrated exactly).
    """
    a, w = traj.cmd[:, col, 0], traj.cmd[:, col, 1]
    vmax = np.maximum(np.abs(traj.state[:-1, col, 3]), np.abs(traj.state[1:, col, 3]))
    dt = float(traj.t[1] - traj.t[0]) if traj.t.size > 1 else 0.0
    w2 = w * w
    return math.sqrt(2.0) * dt**5 / 2880.0 * (vmax * w2 * w2 + 4.0 * np.abs(a * w * w2))


def lyapunov_model(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    K: np.ndarray,
    P: np.ndarray,
    alpha: float,
    b: float | None,
) -> LyapunovModel:
    """The inequality ``V̇ ≤ −αV + 2g√V + c`` that robot ``robot_id``'s design gives.

    Parameters
    ----------
    scenario, traj : Scenario, Trajectory
        The run.
    robot_id : str
        Which robot.
    K : ndarray
        Its published gain.
    P : ndarray
        The Lyapunov matrix that certifies it (:mod:`platoon.tools.verdict.certify`).
    alpha : float
        The certified decay rate.
    b : float or None
        The certified noise weight (Lemma 1), if any.
    """
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    eigs = np.linalg.eigvalsh(P)
    lam_min, lam_max = float(eigs[0]), float(eigs[-1])
    P_half = np.linalg.cholesky(P).T
    pb = float(np.linalg.norm(P_half @ B_MATRIX, 2))
    noise = math.sqrt(scenario.sensors.delta_e())
    dt = scenario.sim.dt
    ev = norms(traj.error[:, i, 2:])
    drift = _rotation(traj, i)
    plant = _integration_error(traj, i)
    accel = traj.accel[:, i, :].copy()
    phi_p = np.zeros(traj.t.size)
    d_dot: np.ndarray | None = None  # ḋ per tick, for a moving offset without feed-forward
    ff: np.ndarray | None = None
    if robot.is_leader:
        ref = make_reference(robot.reference)
        ff = np.array([ref.sample(float(t))[2] for t in traj.t])
        jerk = np.array([ref.jerk_bound(float(t0), float(t0) + dt) for t0 in traj.t[:-1]])
    else:
        j = traj.column(robot.follows)
        drift = drift + _rotation(traj, j)
        plant = plant + _integration_error(traj, j)
        accel -= traj.accel[:, j, :]
        jerk = np.zeros(traj.ticks)
        if robot.feedforward or robot.offset.kind != "constant":
            offset = make_offset(robot.offset)
            samples = [offset.sample(float(t)) for t in traj.t]  # once: (d, ḋ, d̈) per tick
            if robot.feedforward:
                ff = np.array([x[2] for x in samples])
                jerk = np.array(
                    [offset.jerk_bound(float(t0), float(t0) + dt) for t0 in traj.t[:-1]]
                )
            else:
                d_dot = np.array([x[1] for x in samples])
                phi_p = norms(d_dot)
    if ff is not None:
        accel -= ff[:-1]
        drift = drift + dt * jerk
    e_v_rate = norms(accel) + drift
    # ‖e_v‖ over the step from its start and the rate bound, not from the step's end state:
    # an error that jumps must not widen its own allowance.
    e_p_rate = ev[:-1] + dt * e_v_rate + np.maximum(phi_p[:-1], phi_p[1:])
    # A missing tick (salvaged log) is outside every window; keep the arrays finite.
    held = np.nan_to_num(dt * np.sqrt(e_p_rate**2 + e_v_rate**2), nan=0.0)
    drift = np.nan_to_num(drift, nan=0.0)
    root = noise + held  # √Δe'_k
    T = traj.ticks
    c = np.zeros(T)
    g = np.zeros(T)
    c_sensors = 0.0
    terms = ["sampled data", "integration"]
    if b is not None:
        c += b * lam_max * root**2
        c_sensors += b * lam_max * noise**2
        terms.append("noise LMI (b)")
    else:
        g += float(np.linalg.norm(P_half @ B_MATRIX @ K, 2)) * root
        terms.append("noise cross term")
    if not robot.is_leader:
        if robot.sigma > 0.0:
            bp = float(np.linalg.norm(B_MATRIX.T @ P, 2))  # c ≥ ‖BᵀPδ'‖
            c += robust_term_allowance_at(robot.sigma, robot.rho, bp * root)
            c_sensors += robust_term_allowance(P, robot.sigma, robot.rho, noise * noise)
            terms.append("robust term")
        if d_dot is not None:
            phi = np.zeros((traj.t.size, 4))
            phi[:, :2] = d_dot  # φ = [−ḋ, 0, 0]; the sign does not change ‖P^{1/2}φ‖
            g_phi = np.sqrt(np.einsum("ki,ij,kj->k", phi, P, phi))  # ‖P^{1/2}φ‖
            g += np.maximum(g_phi[:-1], g_phi[1:])
            terms.append("offset term phi")
    g += pb * drift
    jump = math.sqrt(lam_max) * np.nan_to_num(plant, nan=0.0)
    return LyapunovModel(P, alpha, c, g, c_sensors, lam_min, lam_max, tuple(terms), ff, jump)
