"""Metrics and guarantee checks of a run, gathered into ``summary.json``.

Each check is ``{name, robot, kind, passed, value, limit, note}``:

- ``kind = "guarantee"``: something the theory promises this robot's design
  (theory.md §3–§4). ``passed`` is ``True``/``False``, or ``None`` when a hypothesis of
  the theorem did not hold in this run (``note`` says which), in which case the theory
  promises nothing and nothing is checked.
- ``kind = "assumption"``: a hypothesis of the theory (Assumption 2), reported as
  measured. A failed assumption does not fail the run; it voids the guarantees that
  depend on it.

A run passes when no guarantee check has ``passed = False``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from platoon.agents.lmi import B as B_MATRIX
from platoon.agents.lmi import robust_term_allowance
from platoon.agents.offsets import make_offset
from platoon.protocol.constants import STEADY_STATE_FRACTION
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, Trajectory

__all__ = ["Check", "DesignInfo", "build_summary", "checks_for_robot", "steady_state_start"]

#: Relative floor below which an error norm counts as "decayed to round-off": the
#: decay check stops comparing there, since float64 cannot follow the bound further.
_DECAY_FLOOR = 1e-9

#: ``‖ḋ(t)‖`` below which the offset term ``φ`` of eq. (21) counts as vanished, m/s.
PHI_TOLERANCE = 1e-9


@dataclass(frozen=True)
class DesignInfo:
    """What the checks need to know of one robot's design (from its gains message)."""

    method: str
    K: np.ndarray
    P: np.ndarray
    certificate: dict[str, Any]


@dataclass(frozen=True)
class Check:
    """One entry of ``summary["checks"]``."""

    name: str
    robot: str
    kind: str
    passed: bool | None
    value: float | None
    limit: float | None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {
            "name": self.name,
            "robot": self.robot,
            "kind": self.kind,
            "passed": self.passed,
            "value": self.value,
            "limit": self.limit,
            "note": self.note,
        }


def steady_state_start(ticks: int) -> int:
    """First tick of the steady-state window (the last 10 % of the run)."""
    return min(ticks, math.floor((1.0 - STEADY_STATE_FRACTION) * ticks))


def _norms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(x * x, axis=-1))


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if x.size else 0.0


def _e0_in_box(e0: np.ndarray, mu1: float, mu2: float) -> bool:
    return bool(np.all(np.abs(e0[:2]) <= mu1) and np.all(np.abs(e0[2:]) <= mu2))


def checks_for_robot(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    design: DesignInfo,
) -> list[Check]:
    """The checks the theory gives robot ``robot_id``'s design in this run.

    Parameters
    ----------
    scenario : Scenario
        The scenario that was run.
    traj : Trajectory
        Its trajectory, with true errors filled in.
    robot_id : str
        Which robot.
    design : DesignInfo
        The robot's gains and certificate.

    Returns
    -------
    list of Check
    """
    robot = scenario.robot(robot_id)
    cert = design.certificate
    checks: list[Check] = []
    certified = bool(cert.get("certified", False))
    alpha = cert.get("alpha")
    if not robot.is_leader:
        j = traj.column(robot.follows)
        peak = _max(_norms(traj.accel[:, j, :]))
        checks.append(
            Check(
                "assumption2",
                robot_id,
                "assumption",
                peak <= robot.sigma,
                peak,
                robot.sigma,
                f"max ||s|| of predecessor {robot.follows} over the run vs sigma",
            )
        )

    if design.method == "gain" and alpha is not None:
        checks.append(
            Check(
                "gain_certified",
                robot_id,
                "guarantee",
                certified,
                None,
                None,
                cert.get("message", ""),
            )
        )

    # Theorem 2 / 5: ||K e(t)|| < eta while e stays in the invariant ellipsoid E.
    eta = cert.get("eta")
    if eta is not None:
        checks.append(_feedback_check(scenario, traj, robot_id, design, float(eta), certified))

    if alpha is None:
        return checks
    # Noise design (Lemma 1 and our follower extension): ||e(inf)|| <= noise_bound.
    bound = cert.get("noise_bound")
    if bound is not None and scenario.sensors.delta_e() > 0.0:
        if _has_odometry_noise(scenario):
            checks.append(
                Check(
                    "noise_bound",
                    robot_id,
                    "guarantee",
                    None,
                    None,
                    float(bound),
                    "heading/speed noise is outside the bound's model",
                )
            )
        else:
            checks.append(
                _envelope_check(
                    "noise_bound",
                    scenario,
                    traj,
                    robot_id,
                    design,
                    float(alpha),
                    float(bound) ** 2,
                    certified,
                )
            )
    # Theorem 1 / 4 in noise-free runs: ||e|| decays at alpha/2 (for a follower with
    # sigma > 0, to the ball its boundary layer leaves).
    if _noise_free(scenario):
        residual_sq = 0.0
        if not robot.is_leader:
            lam_min = float(np.linalg.eigvalsh(design.P)[0])
            residual_sq = robust_term_allowance(design.P, robot.sigma, robot.rho, 0.0) / (
                float(alpha) * lam_min
            )
        checks.append(
            _envelope_check(
                "decay", scenario, traj, robot_id, design, float(alpha), residual_sq, certified
            )
        )
    return checks


def _has_odometry_noise(scenario: Scenario) -> bool:
    s = scenario.sensors
    return s.heading.dist != "none" or s.speed.dist != "none"


def _noise_free(scenario: Scenario) -> bool:
    return scenario.sensors.delta_e() == 0.0 and not _has_odometry_noise(scenario)


def hypotheses_hold_from(scenario: Scenario, traj: Trajectory, robot_id: str) -> int:
    """First tick from which the error-dynamics theorems' hypotheses hold to the end.

       They hold at tick ``k`` when the (a, ω) map is exact (``|v| ≥ v_min``), no input of
       the robot saturates, its speed is below the limit, the world applied the law's own
       command (not its loss policy), and, for a follower,
    its predecessor's acceleration is within
       ``σ`` (Assumption 2) and the offset term ``φ = −ḋ`` is negligible (below
       :data:`PHI_TOLERANCE`, unless feed-forward removes it). Returns ``traj.ticks`` when
       they never do.
    """
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    bad = np.abs(traj.state[:-1, i, 3]) < robot.v_min
    # Input saturation, the speed limit, and ticks where the world applied its loss
    # policy instead of the law all leave the linear error dynamics.
    bad |= np.any(traj.cmd[:, i, :] != traj.requested[:, i, :], axis=1)
    bad |= np.abs(traj.state[1:, i, 3]) >= scenario.limits.speed
    bad |= traj.fallback[:, i] != 0
    # A command computed from an old measurement (channel delay) or a biased payload
    # leaves the error dynamics of the theorems too.
    bad |= traj.age[:, i] != 0
    bad |= traj.tainted[:, i]

    if not robot.is_leader:
        j = traj.column(robot.follows)
        bad |= _norms(traj.accel[:, j, :]) > robot.sigma
        if robot.offset.kind != "constant" and not robot.feedforward:
            offset = make_offset(robot.offset)
            phi = np.array([math.hypot(*offset.sample(float(t))[1]) for t in traj.t[:-1]])
            bad |= phi > PHI_TOLERANCE
    idx = np.flatnonzero(bad)
    return int(idx[-1]) + 1 if idx.size else 0


def _hypotheses_too_late(name: str, robot_id: str, limit: float | None, t0_s: float) -> Check:
    """The not-applicable check of a guarantee whose hypotheses held too late to test it."""
    return Check(
        name,
        robot_id,
        "guarantee",
        None,
        None,
        limit,
        "the hypotheses (|v| >= v_min, no saturation or speed clipping, the law's own "
        "fresh, unbiased command, Assumption 2, phi = 0) did not hold over the last 10 % "
        "of the run "
        f"(only from t = {t0_s:.2f} s)",
    )


def _feedback_check(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    design: DesignInfo,
    eta: float,
    certified: bool,
) -> Check:
    r"""Theorem 2/5 on the run: ``‖K e(t)‖ < η`` for every ``t ≥ t0``.

    The LMI ``[[η²R, Sᵀ], [S, I]] ≻ 0`` gives ``KᵀK ≺ η² P``, so ``‖Ke‖ < η`` on the
    ellipsoid ``E = {eᵀPe ≤ 1}``; the theorem makes ``E`` invariant. With measurement
    noise and (for a follower) the robust term, ``V = eᵀPe`` obeys
    ``V̇ ≤ −αV + 2β√V + γ`` with ``β = ‖P^{1/2}BK‖₂·√Δ_e`` and ``γ`` from
    :func:`platoon.agents.lmi.robust_term_allowance`, so ``V`` never exceeds
    ``max(V(t0), x*²)``, ``x* = (β + √(β² + αγ))/α``. The guarantee therefore applies when
    the hypotheses hold from ``t0`` (:func:`hypotheses_hold_from`), ``V(t0) ≤ 1`` and
    ``x* ≤ 1``. (The paper's box ``|e_p| ≤ μ₁, |e_v| ≤ μ₂`` at ``t = 0`` is a sufficient
    condition for ``V(0) ≤ 1``; robots that start at rest only satisfy the hypotheses
    once they move, hence ``t0``.)
    """
    name = "feedback_bound"
    if not certified:
        return Check(name, robot_id, "guarantee", None, None, eta, "the gain is not certified")
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    err = traj.error[:, i, :]
    t0 = hypotheses_hold_from(scenario, traj, robot_id)
    dt = scenario.sim.dt
    if t0 > steady_state_start(traj.ticks):
        return _hypotheses_too_late(name, robot_id, eta, t0 * dt)
    P = design.P
    alpha = float(design.certificate["alpha"])
    delta_e = scenario.sensors.delta_e()
    P_half = np.linalg.cholesky(P).T
    beta = float(np.linalg.norm(P_half @ B_MATRIX @ design.K, 2)) * math.sqrt(delta_e)
    gamma = 0.0 if robot.is_leader else robust_term_allowance(P, robot.sigma, robot.rho, delta_e)
    x_star = (beta + math.sqrt(beta * beta + alpha * gamma)) / alpha
    level = float(err[t0] @ P @ err[t0])
    in_box = _e0_in_box(err[0], design.certificate["mu1"], design.certificate["mu2"])
    box = "e(0) in the certified box" if in_box else "e(0) outside the certified box"
    if level > 1.0:
        return Check(
            name,
            robot_id,
            "guarantee",
            None,
            None,
            eta,
            f"e(t0)'P e(t0) = {level:.3g} > 1 at t0 = {t0 * dt:.2f} s ({box})",
        )
    if x_star > 1.0:
        return Check(
            name,
            robot_id,
            "guarantee",
            None,
            None,
            eta,
            f"noise and robust term too large for E to stay invariant (x* = {x_star:.3g})",
        )
    value = _max(_norms(err[t0:-1] @ design.K.T))
    return Check(
        name,
        robot_id,
        "guarantee",
        value < eta,
        value,
        eta,
        f"max ||K e|| on the true error from t0 = {t0 * dt:.2f} s; e(t0)'P e(t0) = {level:.3g}, "
        f"x* = {x_star:.3g}; {box}",
    )


def _envelope_check(
    name: str,
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    design: DesignInfo,
    alpha: float,
    residual_sq: float,
    certified: bool,
) -> Check:
    r"""Check ``‖e(t)‖² ≤ κ(P)·e^{−α(t−t0)}·‖e(t0)‖² + r²`` for every ``t ≥ t0``.

    From ``V̇ ≤ −αV + c`` (Theorem 1/4 with ``c = 0``; Lemma 1 and
    :func:`platoon.agents.lmi.robust_term_allowance` otherwise) it follows that
    ``V(t) ≤ e^{−α(t−t0)} V(t0) + c/α``, hence the envelope, with ``r² = c/(α λmin(P))``.
    ``t0`` is :func:`hypotheses_hold_from`; the check applies only when ``t0`` is no later
    than the start of the steady-state window (the last 10 % of the run). For ``decay``
    the value is the largest ratio of ``‖e‖`` to the envelope (limit 1); for
    ``noise_bound`` it is the largest
    ``‖e‖`` over the last 10 % of the run (limit ``r``), and the check also fails if ``‖e‖``
    leaves the envelope anywhere after ``t0``.
    """
    if not certified:
        return Check(name, robot_id, "guarantee", None, None, None, "the gain is not certified")
    i = traj.column(robot_id)
    err_norm = _norms(traj.error[:, i, :])
    t0 = hypotheses_hold_from(scenario, traj, robot_id)
    dt = scenario.sim.dt
    limit = 1.0 if name == "decay" else math.sqrt(residual_sq)
    if t0 > steady_state_start(traj.ticks):
        return _hypotheses_too_late(name, robot_id, limit, t0 * dt)
    eigs = np.linalg.eigvalsh(design.P)
    kappa = float(eigs[-1] / eigs[0])
    tail = err_norm[t0:]
    elapsed = np.arange(tail.size) * dt
    transient_sq = kappa * np.exp(-alpha * elapsed) * float(tail[0]) ** 2
    envelope = np.sqrt(transient_sq + residual_sq)
    # float64 cannot follow an exponential to zero: compare only above a round-off floor.
    live = tail > _DECAY_FLOOR * max(float(tail[0]), 1e-300)
    ratio = _max(tail[live] / envelope[live]) if np.any(live) else 0.0
    within = ratio <= 1.0
    where = f"from t0 = {t0 * dt:.2f} s"
    if name == "decay":
        return Check(
            name,
            robot_id,
            "guarantee",
            within,
            ratio,
            1.0,
            f"max ||e(t)|| / envelope {where} (residual r = {math.sqrt(residual_sq):.3g})",
        )
    ss = max(steady_state_start(traj.ticks), t0)
    steady = _max(err_norm[ss:])
    settled = float(transient_sq[ss - t0]) < 0.01 * residual_sq
    note = f"max ||e|| over the last 10 % of the run; envelope {where} holds: max ratio {ratio:.3g}"
    if not settled:
        note += "; the transient term has not yet decayed below 1 % of the bound"
    return Check(
        name,
        robot_id,
        "guarantee",
        within and (steady <= limit or not settled),
        steady,
        limit,
        note,
    )


def robot_metrics(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    design: DesignInfo,
    saturations: dict[str, int],
) -> dict[str, Any]:
    """The ``summary["robots"][id]`` entry."""
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    err = traj.error[:, i, :]
    ss = steady_state_start(traj.ticks)
    pos = _norms(err[:, :2])
    vel = _norms(err[:, 2:])
    cert = design.certificate
    return {
        "role": robot.role,
        "follows": robot.follows,
        "K": design.K.tolist(),
        "P": design.P.tolist(),
        "design": {"method": design.method, "certificate": cert},
        "final_position_error": float(pos[-1]),
        "final_velocity_error": float(vel[-1]),
        "steady_state_position_error": _max(pos[ss:]),
        "peak_position_error": _max(pos),
        "steady_state_error": _max(_norms(err[ss:])),
        "max_feedback_norm": _max(_norms(err[:-1] @ design.K.T)),
        "max_applied_feedback_norm": _max(_norms(traj.u_fb[:, i, :])),
        "max_u_norm": _max(_norms(traj.u[:, i, :])),
        "max_accel_norm": _max(_norms(traj.accel[:, i, :])),
        "eta": cert.get("eta"),
        "noise_bound": cert.get("noise_bound"),
        "saturations": saturations,
        "held_ticks": int(np.count_nonzero(traj.fallback[:, i] == FALLBACK_HOLD)),
        "braked_ticks": int(np.count_nonzero(traj.fallback[:, i] == FALLBACK_BRAKE)),
        "max_command_age_ticks": int(traj.age[:, i].max(initial=0)),
    }


def build_summary(
    scenario: Scenario,
    traj: Trajectory,
    designs: dict[str, DesignInfo],
    saturations: dict[str, dict[str, int]],
    *,
    mode: str,
    wall_time: float,
    faults: dict[str, dict[str, int]] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble ``summary.json``.

    Parameters
    ----------
    scenario : Scenario
        The scenario that was run (with the seed actually used).
    traj : Trajectory
        The run's trajectory.
    designs : dict
        Robot id → :class:`DesignInfo`.
    saturations : dict
        Robot id → saturation counts.
    mode : str
        ``"in-process"`` or ``"distributed"``.
    wall_time : float
        Wall time of the closed loop, s.
    faults : dict, optional
        Per link, the channel's counts (:meth:`platoon.world.channel.Channel.counts`).
    extra : dict, optional
        Mode-specific sections merged into the top level.
    """
    robots = {}
    checks: list[Check] = []
    for r in scenario.robots:
        robots[r.id] = robot_metrics(scenario, traj, r.id, designs[r.id], saturations[r.id])
        checks.extend(checks_for_robot(scenario, traj, r.id, designs[r.id]))
    failed = [c for c in checks if c.kind == "guarantee" and c.passed is False]
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "scenario_file": scenario.source,
        "seed": scenario.sim.seed,
        "mode": mode,
        "dt": scenario.sim.dt,
        "ticks": traj.ticks,
        "sim_time": traj.ticks * scenario.sim.dt,
        "wall_time": wall_time,
        "ticks_per_second": traj.ticks / wall_time if wall_time > 0 else None,
        "noise_free": _noise_free(scenario),
        "robots": robots,
        "checks": [c.to_dict() for c in checks],
        "passed": not failed,
        "failed_checks": [f"{c.name}:{c.robot}" for c in failed],
        "faults": {
            "scheduled": [f.model_dump(exclude_none=True) for f in scenario.faults],
            "links": faults or {},
        },
    }
    if extra:
        summary.update(extra)
    return summary
