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

from protocol.constants import STEADY_STATE_FRACTION
from protocol.scenario import Scenario
from tools.trajectory import Trajectory

__all__ = ["Check", "DesignInfo", "build_summary", "checks_for_robot", "steady_state_start"]

#: Relative floor below which an error norm counts as "decayed to round-off": the
#: decay check stops comparing there, since float64 cannot follow the bound further.
_DECAY_FLOOR = 1e-9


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
    i = traj.column(robot_id)
    cert = design.certificate
    err = traj.error[:, i, :]
    ticks = traj.ticks
    ss = steady_state_start(ticks)
    checks: list[Check] = []
    certified = bool(cert.get("certified", False))
    alpha = cert.get("alpha")
    phi_zero = True
    assumption2_run = True
    assumption2_steady = True
    if not robot.is_leader:
        j = traj.column(robot.follows)
        s_pred = _norms(traj.accel[:, j, :])
        peak = _max(s_pred)
        assumption2_run = peak <= robot.sigma
        assumption2_steady = _max(s_pred[ss:]) <= robot.sigma
        checks.append(
            Check(
                "assumption2",
                robot_id,
                "assumption",
                assumption2_run,
                peak,
                robot.sigma,
                f"max ||s|| of predecessor {robot.follows} over the run vs sigma",
            )
        )
        phi_zero = robot.offset.kind == "constant" or robot.feedforward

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

    def hypotheses(*, need_phi: bool, steady: bool) -> str:
        missing = []
        if not certified:
            missing.append("the gain is not certified")
        if not robot.is_leader:
            if need_phi and not phi_zero:
                missing.append("the offset varies without feed-forward (phi != 0)")
            if not (assumption2_steady if steady else assumption2_run):
                missing.append("Assumption 2 did not hold")
        return "; ".join(missing)

    # Theorem 2 / 5: ||K e(t)|| < eta for all t when e(0) lies in the mu-box.
    eta = cert.get("eta")
    if eta is not None:
        e0 = err[0]
        fb = _norms(err[:-1] @ design.K.T)
        value = _max(fb)
        in_box = _e0_in_box(e0, cert["mu1"], cert["mu2"])
        missing = hypotheses(need_phi=True, steady=False)
        if not in_box:
            missing = "; ".join(filter(None, ["e(0) is outside the certified box", missing]))
        checks.append(
            Check(
                "feedback_bound",
                robot_id,
                "guarantee",
                None if missing else value < eta,
                value,
                float(eta),
                missing or "max ||K e|| on the true error; e(0) in the certified box",
            )
        )

    # Noise design: ||e(inf)|| <= sqrt((b/alpha) kappa Delta_e).
    bound = cert.get("noise_bound")
    if bound is not None and scenario.sensors.delta_e() > 0.0:
        value = _max(_norms(err[ss:]))
        missing = hypotheses(need_phi=False, steady=True)
        checks.append(
            Check(
                "noise_bound",
                robot_id,
                "guarantee",
                None if missing else value <= bound,
                value,
                float(bound),
                missing or "max ||e|| over the last 10 % of the run",
            )
        )

    # Theorem 1 / 4 in noise-free runs: ||e(t)|| <= sqrt(kappa(P)) e^{-alpha (t-t0)/2} ||e(t0)||.
    if (
        alpha is not None
        and scenario.sensors.delta_e() == 0.0
        and not _has_odometry_noise(scenario)
    ):
        checks.append(
            _decay_check(
                scenario,
                traj,
                robot_id,
                design,
                float(alpha),
                hypotheses(need_phi=True, steady=False),
            )
        )
    return checks


def _has_odometry_noise(scenario: Scenario) -> bool:
    s = scenario.sensors
    return s.heading.dist != "none" or s.speed.dist != "none"


def _decay_check(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    design: DesignInfo,
    alpha: float,
    missing: str,
) -> Check:
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    err_norm = _norms(traj.error[:, i, :])
    speed = np.abs(traj.state[:, i, 3])
    saturated = np.any(traj.cmd[:, i, :] != traj.requested[:, i, :], axis=1)
    # The linear error dynamics hold only where the (a, omega) map is exact (|v| >= v_min)
    # and nothing saturates; the bound is checked from the first tick after which both
    # stay true.
    bad = np.concatenate([(speed[:-1] < robot.v_min) | saturated, [False]])
    idx = np.flatnonzero(bad)
    t0 = int(idx[-1]) + 1 if idx.size else 0
    if missing:
        return Check("decay", robot_id, "guarantee", None, None, 1.0, missing)
    if t0 >= traj.ticks:
        return Check(
            "decay", robot_id, "guarantee", None, None, 1.0, "the (a, omega) map never became exact"
        )
    eigs = np.linalg.eigvalsh(design.P)
    kappa = float(eigs[-1] / eigs[0])
    e_t0 = float(err_norm[t0])
    tail = err_norm[t0:]
    if e_t0 == 0.0:
        return Check("decay", robot_id, "guarantee", True, 0.0, 1.0, "e(t0) = 0")
    dt = scenario.sim.dt
    elapsed = np.arange(tail.size) * dt
    envelope = math.sqrt(kappa) * np.exp(-0.5 * alpha * elapsed) * e_t0
    live = tail > _DECAY_FLOOR * e_t0
    ratio = tail[live] / envelope[live]
    value = _max(ratio)
    return Check(
        "decay",
        robot_id,
        "guarantee",
        value <= 1.0,
        value,
        1.0,
        f"max ||e(t)|| / (sqrt(kappa) e^(-alpha (t-t0)/2) ||e(t0)||) from t0 = {t0 * dt:.2f} s",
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
        "steady_state_error": _max(_norms(err[ss:])),
        "max_feedback_norm": _max(_norms(err[:-1] @ design.K.T)),
        "max_applied_feedback_norm": _max(_norms(traj.u_fb[:, i, :])),
        "max_u_norm": _max(_norms(traj.u[:, i, :])),
        "max_accel_norm": _max(_norms(traj.accel[:, i, :])),
        "eta": cert.get("eta"),
        "noise_bound": cert.get("noise_bound"),
        "saturations": saturations,
    }


def build_summary(
    scenario: Scenario,
    traj: Trajectory,
    designs: dict[str, DesignInfo],
    saturations: dict[str, dict[str, int]],
    *,
    mode: str,
    wall_time: float,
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
        "noise_free": scenario.sensors.delta_e() == 0.0 and not _has_odometry_noise(scenario),
        "robots": robots,
        "checks": [c.to_dict() for c in checks],
        "passed": not failed,
        "failed_checks": [f"{c.name}:{c.robot}" for c in failed],
    }
    if extra:
        summary.update(extra)
    return summary
