"""The per-tick trajectory of a run, and its file format (``trajectory.npz``).

One run of ``T`` ticks and ``N`` robots gives these arrays (documented in
``docs/outputs.md``); robots are in scenario order:

======================  ============  =====================================================
key                     shape         meaning
======================  ============  =====================================================
``t``                   (T+1,)        sim time ``k·dt`` of tick ``k = 0..T``
``robots``              (N,)          robot ids
``follows``             (N,)          predecessor id, ``""`` for the leader
``state``               (T+1, N, 4)   true ``(x, y, θ, v)`` at tick ``k``
``error``               (T+1, N, 4)   true error ``e`` (theory.md §3/§4) at tick ``k``
``target``              (T+1, N, 2)   where the robot should be: reference, or
                                      predecessor + ``d(t)``
``offset``              (T+1, N, 2)   ``d(t)`` for followers, NaN for the leader
``cmd``                 (T, N, 2)     applied ``(a, ω)`` over ``[t_k, t_{k+1})``, saturated
``requested``           (T, N, 2)     ``(a, ω)`` as the agent sent it (or the world's
                                      fallback, see ``fallback``)
``fallback``            (T, N)        0: the agent's command was applied; 1: the world
                                      held the last one; 2: it braked (loss policy)
``age``                 (T, N)        ticks between the measurement behind the applied
                                      command and ``k`` (0 without faults); −1: braking
``tainted``             (T, N)        the applied command derives from a payload the
                                      channel biased (``corrupt`` with ``mode = "bias"``)
``u``                   (T, N, 2)     Cartesian ``u`` of the law
``u_fb``                (T, N, 2)     feedback part ``K ẽ``
``accel``               (T, N, 2)     the robot's actual Cartesian acceleration
                                      at ``t_k`` (``s`` of Assumption 2)
``meas``                (T, N, 6)     the measurement of tick ``k`` as its agent received
                                      it (``pos``, ``vel``, ``θ``, ``v``); NaN: none
``meas_lead``           (T, N)        its ``lead_k``
``meas_biased``         (T, N)        the channel biased it (``corrupt``, ``mode = "bias"``)
``reply``               (T, N, 6)     the first command answering that measurement, as
                                      its agent sent it (``a``, ``ω``, ``u``, ``u_fb``)
``reply_lead``          (T, N)        its ``lead_k`` (−1: nothing fed forward)
``replies``             (T, N)        how many commands answered that measurement
======================  ============  =====================================================

``meas`` and ``reply`` are indexed by the measurement's tick, not by the tick the command
was applied at (``age`` relates the two); they are what the verdict computes each command
again from (docs/verdicts.md, "Law conformance").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import Scenario

__all__ = ["Trajectory"]

_FIELDS = (
    "t",
    "state",
    "error",
    "target",
    "offset",
    "cmd",
    "requested",
    "u",
    "u_fb",
    "accel",
    "fallback",
    "age",
    "tainted",
    "meas",
    "meas_lead",
    "meas_biased",
    "reply",
    "reply_lead",
    "replies",
)

#: The records of what the agents received and sent (:meth:`Trajectory.record_measurements`,
#: :meth:`Trajectory.record_replies`).
_RECORD_FIELDS = ("meas", "meas_lead", "meas_biased", "reply", "reply_lead", "replies")

#: Values of ``Trajectory.fallback``.
FALLBACK_NONE, FALLBACK_HOLD, FALLBACK_BRAKE = 0, 1, 2


@dataclass
class Trajectory:
    """Arrays of one run; see the module docstring for their meaning."""

    robots: tuple[str, ...]
    follows: tuple[str, ...]
    t: np.ndarray
    state: np.ndarray
    error: np.ndarray
    target: np.ndarray
    offset: np.ndarray
    cmd: np.ndarray
    requested: np.ndarray
    u: np.ndarray
    u_fb: np.ndarray
    accel: np.ndarray
    fallback: np.ndarray
    age: np.ndarray
    tainted: np.ndarray
    meas: np.ndarray
    meas_lead: np.ndarray
    meas_biased: np.ndarray
    reply: np.ndarray
    reply_lead: np.ndarray
    replies: np.ndarray

    @classmethod
    def empty(
        cls, robots: tuple[str, ...], follows: tuple[str, ...], ticks: int, dt: float
    ) -> Trajectory:
        """Preallocate the arrays of a run of ``ticks`` ticks."""
        n = len(robots)
        nan = np.nan
        return cls(
            robots=robots,
            follows=follows,
            t=np.arange(ticks + 1, dtype=np.float64) * dt,
            state=np.full((ticks + 1, n, 4), nan),
            error=np.full((ticks + 1, n, 4), nan),
            target=np.full((ticks + 1, n, 2), nan),
            offset=np.full((ticks + 1, n, 2), nan),
            cmd=np.full((ticks, n, 2), nan),
            requested=np.full((ticks, n, 2), nan),
            fallback=np.zeros((ticks, n), dtype=np.int8),
            age=np.zeros((ticks, n), dtype=np.int32),
            tainted=np.zeros((ticks, n), dtype=np.bool_),
            u=np.full((ticks, n, 2), nan),
            u_fb=np.full((ticks, n, 2), nan),
            accel=np.full((ticks, n, 2), nan),
            **_empty_records(ticks, n),
        )

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> Trajectory:
        """Preallocate the arrays of a run of ``scenario`` (robots in file order)."""
        return cls.empty(
            tuple(r.id for r in scenario.robots),
            tuple(r.follows or "" for r in scenario.robots),
            scenario.ticks,
            scenario.sim.dt,
        )

    @property
    def ticks(self) -> int:
        """Number of steps ``T``."""
        return int(self.cmd.shape[0])

    def column(self, robot: str) -> int:
        """Index of ``robot`` along the robot axis."""
        return self.robots.index(robot)

    def save(self, path: Path) -> None:
        """Write ``path`` as an uncompressed ``.npz``."""
        np.savez(
            path,
            robots=np.array(self.robots),
            follows=np.array(self.follows),
            **{f: getattr(self, f) for f in _FIELDS},
        )

    @classmethod
    def load(cls, path: Path) -> Trajectory:
        """Read a file written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            return cls(
                robots=tuple(str(r) for r in z["robots"]),
                follows=tuple(str(r) for r in z["follows"]),
                **{f: z[f] for f in _FIELDS if f in z},
                **_defaults_for_old_files(z),
            )

    def record_command(
        self, k: int, col: int, cmd: Any, fallback: int, age: int, tainted: bool
    ) -> None:
        """Record what robot ``col`` applies over step ``k`` (before saturation)."""
        self.requested[k, col] = (cmd.a, cmd.omega)
        self.u[k, col] = cmd.u
        self.u_fb[k, col] = cmd.u_fb
        self.fallback[k, col] = fallback
        self.age[k, col] = age
        self.tainted[k, col] = tainted

    def record_measurements(
        self,
        delivered: Sequence[Measurement],
        leads: Sequence[int],
        biased: Sequence[bool] | None = None,
    ) -> None:
        """Record measurements as their agents received them (in the order received), with
        each one's ``lead_k`` and whether the channel biased it; the first of several
        deliveries of one tick is kept."""
        rows = self._rows(delivered)
        if rows is None:
            return
        k, col, first, ok = rows
        keep = first[np.isnan(self.meas[k[first], col[first], 0])]
        pick = [delivered[i] for i in ok[keep]]
        values = np.empty((len(pick), 6))
        values[:, 0:2] = [m.pos for m in pick]
        values[:, 2:4] = [m.vel for m in pick]
        values[:, 4] = [m.theta for m in pick]
        values[:, 5] = [m.v for m in pick]
        self.meas[k[keep], col[keep]] = values
        self.meas_lead[k[keep], col[keep]] = np.asarray(leads, dtype=np.int32)[ok[keep]]
        if biased is not None:
            self.meas_biased[k[keep], col[keep]] = np.asarray(biased, dtype=np.bool_)[ok[keep]]

    def record_replies(self, replies: Sequence[Command]) -> None:
        """Record commands as their agents sent them (in the order received), by the tick
        they answer: the first reply to a measurement is kept, ``replies`` counts them all.
        """
        rows = self._rows(replies)
        if rows is None:
            return
        k, col, first, ok = rows
        np.add.at(self.replies, (k, col), 1)
        keep = first[np.isnan(self.reply[k[first], col[first], 0])]
        pick = [replies[i] for i in ok[keep]]
        values = np.empty((len(pick), 6))
        values[:, 0] = [c.a for c in pick]
        values[:, 1] = [c.omega for c in pick]
        values[:, 2:4] = [c.u for c in pick]
        values[:, 4:6] = [c.u_fb for c in pick]
        self.reply[k[keep], col[keep]] = values
        self.reply_lead[k[keep], col[keep]] = [c.lead_k for c in pick]

    def _rows(self, msgs: Sequence[Measurement] | Sequence[Command]) -> tuple[Any, ...] | None:
        """Ticks and columns of the messages of a tick of this run, the positions among
        those of the first one of each (tick, robot), and their indices in ``msgs``."""
        column = {r: i for i, r in enumerate(self.robots)}
        k = np.array([m.k for m in msgs], dtype=np.intp)
        col = np.array([column.get(m.robot, -1) for m in msgs], dtype=np.intp)
        ok = np.flatnonzero((k >= 0) & (k < self.ticks) & (col >= 0))
        if not ok.size:
            return None
        k, col = k[ok], col[ok]
        _, first = np.unique(k * len(self.robots) + col, return_index=True)
        return k, col, first, ok

    def equal(self, other: Trajectory, *, records: bool = True) -> bool:
        """Bit-identical comparison of every array (NaN equals NaN).

        ``records=False`` leaves out the records of what the agents received and sent
        (``meas…``, ``reply…``): of two runs that move alike they may differ, as when an
        agent process frozen by SIGSTOP answers late, after its thaw, the measurements it
        had queued (the world records those replies and discards them; the reference,
        which models a frozen agent as answering nothing, has none), or when a delay sits
        on the measurement link instead of the command link.
        """
        if self.robots != other.robots or self.follows != other.follows:
            return False
        fields = _FIELDS if records else tuple(f for f in _FIELDS if f not in _RECORD_FIELDS)
        return all(
            np.array_equal(getattr(self, f), getattr(other, f), equal_nan=True) for f in fields
        )


def _empty_records(ticks: int, n: int) -> dict[str, np.ndarray]:
    """The measurement and reply records of a run of ``ticks`` ticks, none received yet."""
    return {
        "meas": np.full((ticks, n, 6), np.nan),
        "meas_lead": np.full((ticks, n), -1, dtype=np.int32),
        "meas_biased": np.zeros((ticks, n), dtype=np.bool_),
        "reply": np.full((ticks, n, 6), np.nan),
        "reply_lead": np.full((ticks, n), -1, dtype=np.int32),
        "replies": np.zeros((ticks, n), dtype=np.int16),
    }


def _defaults_for_old_files(z: Any) -> dict[str, np.ndarray]:
    """What a file written before a field existed lacks: ``age`` and ``tainted`` (before
    faults existed: none then), and the measurement and reply records (none recorded)."""
    shape = z["fallback"].shape
    out: dict[str, np.ndarray] = {}
    if "age" not in z:
        out["age"] = np.zeros(shape, dtype=np.int32)
    if "tainted" not in z:
        out["tainted"] = np.zeros(shape, dtype=np.bool_)
    if "meas" not in z:
        out.update(_empty_records(*shape))
    return out
