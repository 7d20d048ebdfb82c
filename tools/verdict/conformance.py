r"""Law conformance: every command of a built-in law, computed again (docs/verdicts.md).

A robot held to a built-in law (:func:`platoon.tools.verdict.claims.law_of`) must send,
for the measurement of each tick ``k`` it answers, exactly the command that law gives
from that measurement, with the gain ``K`` and Lyapunov matrix ``P`` it published:

- the paper's leader law (9): ``u = K ẽ + a_r(t_k)``, with
  ``ẽ = (pos − p_r, vel − ṗ_r)``;
- the paper's follower law (22) with the boundary layer of theory.md §4:
  ``u = K ẽ + d̈ − σ BᵀPẽ / max(‖BᵀPẽ‖, ρ)``, with ``ẽ = (pos − d, vel − ḋ)`` (``ḋ`` and
  ``d̈`` only with ``feedforward``);
- the string-stable law: the same plus the predecessor's ``u`` of the command the
  follower names in ``lead_k``, which must be the predecessor's answer to the measurement
  the world handed it (``Measurement.lead_k``) whenever that answer exists (in lockstep;
  in realtime an older one is admitted, as the agent may stop waiting);

then ``(a, ω) = (cos θ u₁ + sin θ u₂, (−sin θ u₁ + cos θ u₂)/v_eff)`` with the measured
``θ``, ``v`` (theory.md §2). The computation is this module's own, vectorised over the
run, so that a fault in the agents' implementation (:mod:`platoon.agents.control`) is not
repeated here. It uses the recorded measurement and reply of every tick
(``Trajectory.meas``, ``reply``), so it works from a log alone and for any agent.

**Tolerance.** The two computations round differently, nothing else. Each output is a sum
of at most ``n = 16`` rounded products and quotients, so each computation is within
``γ_n·S ≈ nε·S`` of the exact value, with ``ε = 2⁻⁵³`` and ``S`` the sum of the absolute
values of the terms (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed.,
§3.1; ``cos`` and ``sin`` are within 4 ulp in both libraries). Their difference is then
within ``2nε·S``; the check admits :data:`TOLERANCE_ULPS` ``= 64 ≥ 2n`` times ``ε·S``, per
component, per tick. Any bug that changes a command by more than about ``1e-14`` of its
size is FAILED, at its first tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from platoon.agents.offsets import make_offset
from platoon.agents.references import make_reference
from platoon.protocol.constants import LAW_STRING_STABLE
from platoon.protocol.scenario import Robot, Scenario
from platoon.protocol.trajectory import Trajectory

__all__ = ["TOLERANCE_ULPS", "Conformance", "conformance"]

#: Admitted difference between a command and the verdict's computation of it, in units of
#: ``ε·S`` (module docstring).
TOLERANCE_ULPS = 64.0
_EPS = float(np.finfo(np.float64).eps) / 2.0  # unit roundoff 2^-53
#: What each column of ``Trajectory.reply`` is, for the notes.
_COMPONENTS = ("a", "omega", "u_x", "u_y", "u_fb_x", "u_fb_y")


@dataclass(frozen=True)
class Conformance:
    """The outcome of computing one robot's commands again.

    Attributes
    ----------
    checked : int
        Replies compared (those whose measurement is recorded).
    ratio : float
        The largest ``|sent − computed| / tolerance`` over them (≤ 1 conforms).
    first : int or None
        Tick of the first reply that does not conform.
    problem : str
        What was wrong at ``first`` (empty if nothing).
    bad : int
        Replies that do not conform.
    """

    checked: int
    ratio: float
    first: int | None
    problem: str
    bad: int


def _samples(fn: object, t: np.ndarray) -> np.ndarray:
    """``(p, ṗ, p̈)`` of a reference or offset at times ``t``, shape (len(t), 3, 2)."""
    sample = fn.sample  # type: ignore[attr-defined]
    return np.array([sample(float(x)) for x in t], dtype=np.float64).reshape(-1, 3, 2)


def _expected(
    robot: Robot,
    K: np.ndarray,
    P: np.ndarray,
    meas: np.ndarray,
    t: np.ndarray,
    lead_u: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The law's ``(a, ω, u, u_fb)`` for each measurement row, and the tolerance of each."""
    px, py, vx, vy, th, v = (meas[:, j] for j in range(6))
    if robot.is_leader:
        ref = _samples(make_reference(robot.reference), t)  # type: ignore[arg-type]
        e = np.stack([px - ref[:, 0, 0], py - ref[:, 0, 1], vx - ref[:, 1, 0], vy - ref[:, 1, 1]])
        ff = ref[:, 2, :].T
    else:
        off = _samples(make_offset(robot.offset), t)  # type: ignore[arg-type]
        if robot.feedforward:
            dd, ff = off[:, 1, :].T, off[:, 2, :].T
        else:
            dd, ff = np.zeros((2, t.size)), np.zeros((2, t.size))
        e = np.stack([px - off[:, 0, 0], py - off[:, 0, 1], vx - dd[0], vy - dd[1]])
    # K e row by row, each sum in the order the law adds it (left to right).
    fb = np.stack(
        [K[r, 0] * e[0] + K[r, 1] * e[1] + K[r, 2] * e[2] + K[r, 3] * e[3] for r in range(2)]
    )
    size = np.stack([sum(abs(K[r, j] * e[j]) for j in range(4)) for r in range(2)])
    u = fb + ff
    size = size + np.abs(ff)
    if lead_u is not None:
        u = u + lead_u.T
        size = size + np.abs(lead_u.T)
    sigma = 0.0 if robot.is_leader else robot.sigma
    if sigma > 0.0:
        BtP = P[2:4, :]
        w = np.stack(
            [
                BtP[r, 0] * e[0] + BtP[r, 1] * e[1] + BtP[r, 2] * e[2] + BtP[r, 3] * e[3]
                for r in range(2)
            ]
        )
        scale = sigma / np.maximum(np.hypot(w[0], w[1]), robot.rho)
        u = u - scale * w
        w_size = np.stack([sum(abs(BtP[r, j] * e[j]) for j in range(4)) for r in range(2)])
        size = size + scale * w_size
    c, s = np.cos(th), np.sin(th)
    mag = np.maximum(np.abs(v), robot.v_min)
    v_eff = np.where(v >= 0.0, mag, -mag)
    a = c * u[0] + s * u[1]
    omega = (-s * u[0] + c * u[1]) / v_eff
    tol_u = TOLERANCE_ULPS * _EPS * size
    # The map adds the trigonometric and final roundings to the error carried from u.
    tol_map = tol_u[0] + tol_u[1] + TOLERANCE_ULPS * _EPS * (np.abs(u[0]) + np.abs(u[1]))
    got = np.stack([a, omega, u[0], u[1], fb[0], fb[1]], axis=1)
    tol = np.stack(
        [
            tol_map,
            tol_map / np.abs(v_eff),
            tol_u[0],
            tol_u[1],
            TOLERANCE_ULPS * _EPS * size[0],
            TOLERANCE_ULPS * _EPS * size[1],
        ],
        axis=1,
    )
    return got, tol


def _first(ks: np.ndarray, bad: np.ndarray, say: Callable[[int], str]) -> list[tuple[int, str]]:
    """``[(tick, what)]`` of the first of the positions ``bad`` (empty if none)."""
    if not bad.size:
        return []
    n = int(bad[0])
    return [(int(ks[n]), say(n))]


def _fed_forward(
    traj: Trajectory, i: int, j: int, ks: np.ndarray, lockstep: bool
) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """The predecessor's ``u`` each reply says it fed forward, and what is wrong with it.

    A reply names, in ``lead_k``, the predecessor's command it added (−1: none yet); that
    command must exist and not be newer than the tick the world handed the predecessor,
    and in lockstep it must be the predecessor's answer to that tick when there is one.
    """
    lead = traj.reply_lead[ks, i]
    handed = traj.meas_lead[ks, i]
    inside = (lead >= 0) & (lead < traj.ticks)
    sent = np.zeros(ks.size, dtype=bool)
    sent[inside] = traj.replies[lead[inside], j] > 0
    u = np.zeros((ks.size, 2))
    u[inside] = traj.reply[lead[inside], j, 2:4]
    problems = _first(
        ks,
        np.flatnonzero((lead >= 0) & ~sent),
        lambda n: (
            f"it fed forward the predecessor's command of tick {int(lead[n])}, "
            "which the predecessor never sent"
        ),
    )
    problems += _first(
        ks,
        np.flatnonzero((lead < -1) | (lead > np.maximum(handed, -1))),
        lambda n: (
            f"it fed forward the predecessor's command of tick {int(lead[n])}, newer "
            f"than the tick the predecessor was handed ({int(handed[n])})"
        ),
    )
    if lockstep:
        h_in = (handed >= 0) & (handed < traj.ticks)
        there = np.zeros(ks.size, dtype=bool)
        there[h_in] = traj.replies[handed[h_in], j] > 0
        problems += _first(
            ks,
            np.flatnonzero(there & (lead != handed)),
            lambda n: (
                f"at tick {int(ks[n])} it fed forward the predecessor's command of "
                f"tick {int(lead[n])}, not its answer to tick {int(handed[n])}"
            ),
        )
    return u, problems


def conformance(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    law: str,
    K: np.ndarray,
    P: np.ndarray,
    *,
    lockstep: bool = True,
) -> Conformance:
    """Compute robot ``robot_id``'s commands again under built-in law ``law``.

    Parameters
    ----------
    scenario, traj : Scenario, Trajectory
        The run, with its measurement and reply records.
    robot_id : str
        Which robot.
    law : {"paper", "string-stable"}
        The law it is held to.
    K, P : ndarray
        Its published gain and Lyapunov matrix (the law's parameters).
    lockstep : bool
        A string-stable follower must feed forward its predecessor's answer to the
        measurement the world handed the predecessor whenever that answer exists (a
        realtime agent may stop waiting for it, and feed an older one forward).
    """
    robot = scenario.robot(robot_id)
    i = traj.column(robot_id)
    replies = traj.replies[:, i]
    answered = np.flatnonzero(replies > 0)
    # A reply whose measurement is not in the record (a salvaged log, a live view whose
    # ring dropped it) cannot be computed again: it is left out, and the coverage says so.
    ks = answered[~np.isnan(traj.meas[answered, i, 0])]
    twice = np.flatnonzero(replies > 1)
    problems = _first(
        twice,
        np.arange(twice.size),
        lambda n: (
            f"the measurement of tick {int(twice[n])} was answered {int(replies[twice[n]])} times"
        ),
    )
    lead_u = None
    if law == LAW_STRING_STABLE and not robot.is_leader:
        j = traj.column(robot.follows)  # type: ignore[arg-type]
        lead_u, wrong = _fed_forward(traj, i, j, ks, lockstep)
        problems += wrong
    else:
        lead = traj.reply_lead[ks, i]
        problems += _first(
            ks,
            np.flatnonzero(lead != -1),
            lambda n: (
                f"at tick {int(ks[n])} it says it fed forward a command (lead_k = "
                f"{int(lead[n])}), which the {law} law does not"
            ),
        )
    got, tol = _expected(robot, K, P, traj.meas[ks, i], ks * scenario.sim.dt, lead_u)
    sent = traj.reply[ks, i]
    dev = np.abs(sent - got)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(dev == 0.0, 0.0, dev / tol)
    ratio = np.where(np.isfinite(ratio), ratio, math.inf)  # a NaN or an inf never conforms
    per_tick = ratio.max(axis=1) if ks.size else np.zeros(0)
    off = np.flatnonzero(per_tick > 1.0)

    def differs(n: int) -> str:
        c = int(np.argmax(ratio[n]))
        return (
            f"at tick {int(ks[n])} it sent {_COMPONENTS[c]} = {sent[n, c]:.9g}, the {law} law "
            f"gives {got[n, c]:.9g} (difference {dev[n, c]:.3g}, tolerance {tol[n, c]:.2g})"
        )

    problems = sorted(problems + _first(ks, off, differs))
    return Conformance(
        checked=int(ks.size),
        ratio=float(per_tick.max()) if per_tick.size else 0.0,
        first=problems[0][0] if problems else None,
        problem=problems[0][1] if problems else "",
        bad=int(off.size) + int(twice.size),
    )
