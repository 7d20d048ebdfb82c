"""Metrics, checks and the verdict of a run, gathered into its :class:`Summary`.

The checks and the verdict are this package's; this module adds the per-robot metrics and
assembles the typed summary, which becomes ``summary.json`` at the file's edge
(``Summary.to_dict``, docs/outputs.md).
"""

from __future__ import annotations

import math
import shlex
from typing import Any

import numpy as np

from platoon.protocol.constants import STEADY_STATE_FRACTION
from platoon.protocol.errors import PlatoonError
from platoon.protocol.scenario import Scenario, parse_scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, Trajectory
from platoon.tools.verdict import hypotheses
from platoon.tools.verdict.checks import Check, DesignInfo, RobotEvaluation, evaluate_robot
from platoon.tools.verdict.records import (
    Assumption2Record,
    DesignRecord,
    FaultsSection,
    HypothesesRecord,
    LimitsRecord,
    RobotSummary,
    SaturationRecord,
    Summary,
)
from platoon.tools.verdict.requirements import monitor
from platoon.tools.verdict.string_certificate import LinkGain, link_gains, string_checks
from platoon.tools.verdict.string_growth import string_growth
from platoon.tools.verdict.verdict import Verdict, decide

__all__ = [
    "DesignInfo",
    "build_summary",
    "evaluate_run",
    "reproduce_command",
    "steady_state_start",
]

#: Windows listed per robot in ``summary.json`` (the count is always given).
_LISTED_WINDOWS = 20


def steady_state_start(ticks: int) -> int:
    """First tick of the steady-state window (the last 10 % of the run)."""
    return min(ticks, math.floor((1.0 - STEADY_STATE_FRACTION) * ticks))


def _norms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(x * x, axis=-1))


def _max(x: np.ndarray) -> float:
    return float(hypotheses.nanmax(x)) if x.size else 0.0


def evaluate_run(
    scenario: Scenario,
    traj: Trajectory,
    designs: dict[str, DesignInfo],
    *,
    lockstep: bool = True,
) -> tuple[list[Check], Verdict, dict[str, RobotEvaluation], list[LinkGain]]:
    """Every robot's checks, the verdict, each robot's evaluation and each link's string
    gain of a run."""
    evals = {
        r.id: evaluate_robot(scenario, traj, r.id, designs[r.id], lockstep=lockstep)
        for r in scenario.robots
    }
    checks = [c for e in evals.values() for c in e.checks]
    gains = link_gains(
        scenario,
        traj,
        {rid: (e.published.K, e.published.P, e.claims.law) for rid, e in evals.items()},
    )
    checks += string_checks(gains, scenario.sim.dt)
    checks += [q.check() for q in monitor(scenario, traj)]
    claims = {rid: e.no_claim for rid, e in evals.items()}
    return checks, decide(checks, claims), evals, gains


def _matrix(M: np.ndarray) -> list[list[float | None]]:
    """A matrix as lists, a non-finite entry as None (a pinned gain's NaN ``P``)."""
    return [[float(x) if math.isfinite(x) else None for x in row] for row in np.asarray(M)]


def robot_metrics(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    design: DesignInfo,
    saturations: dict[str, int],
    ev: RobotEvaluation,
) -> RobotSummary:
    """One robot's results: its design, its errors, inputs, faults and hypotheses."""
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    err = traj.error[:, i, :]
    ss = steady_state_start(traj.ticks)
    pos = _norms(err[:, :2])
    vel = _norms(err[:, 2:])
    cert = ev.certification
    return RobotSummary(
        role=robot.role,
        follows=robot.follows,
        K=_matrix(design.K),
        P=_matrix(design.P),
        design=DesignRecord(
            method=design.method,
            certificate=dict(design.certificate),
            claims_certified=ev.published.certified,
        ),
        final_position_error=float(pos[-1]),
        final_velocity_error=float(vel[-1]),
        steady_state_position_error=_max(pos[ss:]),
        peak_position_error=_max(pos),
        steady_state_error=_max(_norms(err[ss:])),
        max_feedback_norm=_max(_norms(err[:-1] @ design.K.T)),
        max_applied_feedback_norm=_max(_norms(traj.u_fb[:, i, :])),
        max_u_norm=_max(_norms(traj.u[:, i, :])),
        max_accel_norm=_max(_norms(traj.accel[:, i, :])),
        # What the verdict certified, not what the certificate says (docs/outputs.md).
        eta=cert.eta if cert.ok else None,
        noise_bound=cert.noise_bound if cert.ok else None,
        alpha=cert.alpha if cert.ok else None,
        law=ev.claims.law,
        saturations=SaturationRecord(**saturations),
        held_ticks=int(np.count_nonzero(traj.fallback[:, i] == FALLBACK_HOLD)),
        braked_ticks=int(np.count_nonzero(traj.fallback[:, i] == FALLBACK_BRAKE)),
        max_command_age_ticks=int(traj.age[:, i].max(initial=0)),
        assumption2=_assumption2(scenario, traj, robot_id),
        hypotheses=_hypotheses_entry(ev.hypotheses, scenario.sim.dt),
    )


def _assumption2(scenario: Scenario, traj: Trajectory, robot_id: str) -> Assumption2Record | None:
    """The predecessor's measured ``max ‖s‖`` against ``σ`` (theory.md §4), for a follower."""
    robot = scenario.robot(robot_id)
    if robot.is_leader:
        return None
    s = _norms(traj.accel[:, traj.column(robot.follows), :])
    return Assumption2Record(
        predecessor=robot.follows,  # type: ignore[arg-type]
        sigma=robot.sigma,
        max_predecessor_accel=_max(s),
        held_fraction=float(np.count_nonzero(s <= robot.sigma)) / s.size if s.size else 0.0,
    )


def _hypotheses_entry(hyp: hypotheses.Hypotheses, dt: float) -> HypothesesRecord:
    windows = [[w.start * dt, w.end * dt] for w in hyp.windows]
    return HypothesesRecord(
        coverage=hyp.coverage,
        failed_steps=dict(hyp.failed),
        windows=windows[:_LISTED_WINDOWS],
        window_count=len(windows),
    )


def reproduce_command(scenario: Scenario, mode: str, extra: dict[str, Any]) -> str | None:
    """The shell command that runs ``scenario`` again as this run ran (``Summary.command``).

    Built from what the summary knows: the scenario's file, the seed actually used
    (always given, so a later edit of the file's seed does not change it), ``--noise-free``
    when the run was noise-free and the file is not, and the mode: ``--in-process``, or
    for a distributed run its ``--clock`` and ``--policy`` (in ``extra``). A summary
    recomputed from a log (``mode = "log"``) gives ``platoon rerun LOG``, which runs the
    log's own scenario and seed again. ``None`` when no such command gives back
    ``scenario``: one not read from a file, or changed in Python after loading (a sweep's
    added fault, an API caller's edit); and for any other mode. Not recorded, so not in
    the command: ``--hold``, ``--deadline``, an in-process ``--policy``,
    ``--agent-command``, ``--secure`` and live faults (docs/outputs.md).
    """
    if mode == "log":
        log = extra.get("log")
        return shlex.join(["platoon", "rerun", str(log)]) if log else None
    if mode not in ("in-process", "distributed"):
        return None  # e.g. a live viewer's partial summary: it is not a run of its own
    if not scenario.text or scenario.source.startswith("<"):
        return None
    try:
        from_file = parse_scenario(scenario.text, scenario.source)
    except PlatoonError:  # a text that is not what the scenario was parsed from
        return None
    noise_free = scenario.sensors.is_noise_free and not from_file.sensors.is_noise_free
    if from_file.with_overrides(seed=scenario.sim.seed, noise_free=noise_free) != scenario:
        return None
    argv = ["platoon", "run", scenario.source]
    if mode == "in-process":
        argv.append("--in-process")
    argv += ["--seed", str(scenario.sim.seed)]
    if noise_free:
        argv.append("--noise-free")
    for option in ("clock", "policy"):
        value = extra.get(option)
        if mode == "distributed" and isinstance(value, str):
            argv += [f"--{option}", value]
    return shlex.join(argv)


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
    lockstep: bool = True,
) -> Summary:
    """The run's summary (``summary.json``, typed).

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
        Mode-specific sections (``Summary.extra``; ``summary.json``'s top level).
    lockstep : bool
        The run's clock was lockstep (the in-process reference's is).
    """
    checks, verdict, evals, gains = evaluate_run(scenario, traj, designs, lockstep=lockstep)
    robots = {
        r.id: robot_metrics(scenario, traj, r.id, designs[r.id], saturations[r.id], evals[r.id])
        for r in scenario.robots
    }
    extra = dict(extra or {})
    return Summary(
        scenario=scenario.name,
        scenario_file=scenario.source,
        seed=scenario.sim.seed,
        mode=mode,
        dt=scenario.sim.dt,
        ticks=traj.ticks,
        sim_time=traj.ticks * scenario.sim.dt,
        wall_time=wall_time,
        ticks_per_second=traj.ticks / wall_time if wall_time > 0 else None,
        noise_free=scenario.sensors.delta_e() == 0.0 and not hypotheses.odometry_noise(scenario),
        limits=LimitsRecord(**scenario.limits.model_dump()),
        robots=robots,
        checks=checks,
        verdict=verdict.status,
        passed=verdict.passed,
        failed_checks=list(verdict.failed),
        not_verified=list(verdict.reasons),
        checks_evaluated=verdict.evaluated,
        string=string_growth(scenario, traj, steady_state_start(traj.ticks), gains),
        faults=FaultsSection(
            scheduled=[f.model_dump(exclude_none=True) for f in scenario.faults],
            links=faults or {},
        ),
        command=reproduce_command(scenario, mode, extra),
        extra=extra,
    )
