"""A scenario's requirements, monitored as Signal Temporal Logic formulas (docs/verdicts.md).

Each ``[[requirement]]`` (:mod:`platoon.protocol.requirements`) is an STL formula over
signals of the run, evaluated offline with rtamt's discrete-time monitor on the ticks
``t_k = k·dt`` (the robustness at ``t = 0`` is the requirement's): positive robustness is
the margin by which it held, negative by how much it failed. A requirement that fails is
FAILED, whatever the theorems say; it is a statement about the task, not about a theorem.

The signals, one sample per tick (``input`` holds its last value at ``t_T``):

==================  ==================================================  =====
signal              value                                               unit
==================  ==================================================  =====
``position_error``  ``‖e_p‖``: a leader's tracking error, a follower's    m
                    formation error (its true error, as everywhere)
``error``           ``‖e‖`` (all four components)                        mixed
``speed``           ``|v|``                                              m/s
``input``           the applied Cartesian acceleration ``‖M(θ,v)(a,ω)‖``  m/s²
``min_distance``    the least distance between two of the robots         m
==================  ==================================================  =====

A built-in kind takes the largest of its robots' signals (the smallest distance), so one
formula covers them all and the worst robot is named. On a run in progress (the live
view) or a salvaged log, a requirement is evaluated on the ticks recorded so far; until its
window begins it is not evaluated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from platoon.protocol.requirements import (
    MinDistanceRequirement,
    Requirement,
    StlRequirement,
    import_rtamt,
    requirement_name,
)
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict.hypotheses import norms
from platoon.tools.verdict.records import Check
from platoon.tools.verdict.status import FAILED, NOT_EVALUATED, PASSED

__all__ = ["RequirementResult", "monitor"]


@dataclass(frozen=True)
class RequirementResult:
    """One requirement's outcome.

    Attributes
    ----------
    name, kind, formula : str
        The requirement and the STL formula monitored.
    robots : tuple of str
        The robots it constrains.
    robustness : float or None
        rtamt's robustness at ``t = 0`` (``None``: not evaluated).
    status : str
        ``passed`` (robustness ≥ 0), ``failed`` or ``not evaluated``.
    at : float or None
        A built-in kind: the first time in its window at which the bound was broken.
    worst : str or None
        A built-in kind: the robot (``a-b``: the pair) at the worst sample.
    coverage : float
        Fraction of the run's ticks the formula was evaluated on.
    note : str
        What was found, in words.
    """

    name: str
    kind: str
    formula: str
    robots: tuple[str, ...]
    robustness: float | None
    status: str
    at: float | None
    worst: str | None
    coverage: float
    note: str

    def check(self) -> Check:
        """The result as a check (``requirement:<name>``) for the verdict."""
        return Check(
            "requirement",
            self.name,
            self.status,
            self.robustness,
            None,
            self.coverage,
            self.note,
            self.at,
        )


def _recorded(traj: Trajectory) -> int:
    """Ticks ``0 … n−1`` recorded without a gap (a run in progress, a salvaged log)."""
    missing = np.flatnonzero(np.isnan(traj.state[:, :, 0]).any(axis=1))
    return int(missing[0]) if missing.size else traj.t.size


def _robot_signal(traj: Trajectory, kind: str, col: int, n: int) -> np.ndarray:
    if kind == "position_error":
        return norms(traj.error[:n, col, :2])
    if kind == "error":
        return norms(traj.error[:n, col, :])
    if kind == "speed":
        return np.abs(traj.state[:n, col, 3])
    accel = norms(traj.accel[:, col, :])  # T samples: hold the last at t_T
    return np.append(accel, accel[-1:])[:n]


def _distances(traj: Trajectory, robots: tuple[str, ...], n: int) -> tuple[np.ndarray, list[str]]:
    cols = [traj.column(r) for r in robots]
    pairs = list(combinations(range(len(cols)), 2))
    p = traj.state[:n, :, :2]
    d = np.stack([norms(p[:, cols[a]] - p[:, cols[b]]) for a, b in pairs], axis=1)
    return d, [f"{robots[a]}-{robots[b]}" for a, b in pairs]


def _evaluate(formula: str, signals: dict[str, np.ndarray], dt: float) -> float:
    """rtamt's discrete-time robustness of ``formula`` at ``t = 0``."""
    rtamt = import_rtamt()
    spec = rtamt.StlDiscreteTimeSpecification()
    for name in signals:
        spec.declare_var(name, "float")
    spec.set_sampling_period(round(dt * 1e6), "us", 0.01)
    spec.spec = formula
    spec.parse()
    n = len(next(iter(signals.values())))
    data = {"time": (np.arange(n) * dt).tolist(), **{k: v.tolist() for k, v in signals.items()}}
    return float(spec.evaluate(data)[0][1])


def _one(
    scenario: Scenario, traj: Trajectory, q: Requirement, name: str, n: int
) -> RequirementResult:
    dt = scenario.sim.dt
    duration = scenario.sim.duration
    formula = q.formula(duration)
    robots = tuple(getattr(q, "robots", None) or (r.id for r in scenario.robots))
    cover = max(n - 1, 0) / traj.ticks if traj.ticks else 0.0
    worst: str | None = None
    at: float | None = None
    if isinstance(q, StlRequirement):
        sigs: dict[str, np.ndarray] = {}
        by_id = {r.id.replace("-", "_"): r.id for r in scenario.robots}
        for sig, rid in q.signals():
            if rid is None:
                d, _ = _distances(traj, tuple(r.id for r in scenario.robots), n)
                sigs[sig] = d.min(axis=1) if d.size else np.full(n, math.inf)
            else:
                kind = sig[: -len(rid) - 1]
                sigs[sig] = _robot_signal(traj, kind, traj.column(by_id[rid]), n)
        series = sigs
    else:
        lo = round(q.after / dt)
        hi = min(n - 1, round((q.until if q.until is not None else duration) / dt))
        if isinstance(q, MinDistanceRequirement):
            d, labels = _distances(traj, robots, n)
            signal = d.min(axis=1)
            bad = signal < q.min
            pick = lambda k: labels[int(np.argmin(d[k]))]  # noqa: E731
            signal_name = "min_distance"
        else:
            kind = q.kind
            per = np.stack([_robot_signal(traj, kind, traj.column(r), n) for r in robots], axis=1)
            signal = per.max(axis=1)
            bad = signal > q.max
            pick = lambda k: robots[int(np.argmax(per[k]))]  # noqa: E731
            signal_name = kind
        if hi < lo:
            where = "after the run's end" if q.after >= duration else "after the ticks recorded"
            return RequirementResult(
                name,
                q.kind,
                formula,
                robots,
                None,
                NOT_EVALUATED,
                None,
                None,
                0.0,
                f"its window begins at {q.after:g} s, {where} ({formula})",
            )
        window = np.arange(lo, hi + 1)
        worst_k = int(
            window[np.argmin(signal[window])]
            if signal_name == "min_distance"
            else window[np.argmax(signal[window])]
        )
        worst = pick(worst_k)
        first = window[bad[window]]
        at = float(first[0] * dt) if first.size else None
        series = {signal_name: signal}
    if n < 2:
        return RequirementResult(
            name, q.kind, formula, robots, None, NOT_EVALUATED, None, None, 0.0, "no tick recorded"
        )
    rob = _evaluate(formula, series, dt)
    if not math.isfinite(rob):
        return RequirementResult(
            name,
            q.kind,
            formula,
            robots,
            None,
            NOT_EVALUATED,
            None,
            worst,
            cover,
            f"not evaluated on the ticks recorded ({formula})",
        )
    status = PASSED if rob >= 0.0 else FAILED
    where = "" if worst is None else f"; worst: {worst}"
    when = "" if at is None else f"; first broken at t = {at:.2f} s"
    note = f"{formula}: robustness {rob:.4g}{where}{when}"
    return RequirementResult(name, q.kind, formula, robots, rob, status, at, worst, cover, note)


def monitor(scenario: Scenario, traj: Trajectory) -> list[RequirementResult]:
    """Every requirement of ``scenario`` evaluated on ``traj`` (true errors filled in)."""
    n = _recorded(traj)
    reqs = scenario.requirements
    return [_one(scenario, traj, q, requirement_name(q, i, reqs), n) for i, q in enumerate(reqs)]
