"""How errors grow along a chain (string stability, theory.md §4).

For every follower ``i`` with predecessor ``j``, the ratios of its peak and steady-state
position errors to ``j``'s, and its distance from its ideal slot relative to the leader's
reference: ``‖p_i(t) − (p_r(t) + Σ d(t))‖``, the sum of the offsets along the chain from
the leader to ``i``. A ratio above 1 on every link is string instability; the slot
distance is what a user of the whole platoon sees.
"""

from __future__ import annotations

from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict.hypotheses import nanmax, norms
from platoon.tools.verdict.records import SlotDistance, StringLink, StringSection
from platoon.tools.verdict.string_certificate import LinkGain

__all__ = ["string_growth"]


def _ratio(a: float, b: float) -> float | None:
    return a / b if b > 0.0 else None


def string_growth(
    scenario: Scenario, traj: Trajectory, steady_from: int, gains: list[LinkGain] | None = None
) -> StringSection | None:
    """The summary's string section, or ``None`` for a run without followers.

    Parameters
    ----------
    scenario, traj : Scenario, Trajectory
        The run, with true errors, targets and offsets filled in.
    steady_from : int
        First tick of the steady-state window.
    gains : list of LinkGain, optional
        Each link's certified and measured gain (:mod:`.string_certificate`).
    """
    if all(r.is_leader for r in scenario.robots):
        return None
    leader = next(r for r in scenario.robots if r.is_leader)
    pos_err = norms(traj.error[:, :, :2])
    peak = nanmax(pos_err, axis=0)
    steady = nanmax(pos_err[steady_from:], axis=0)
    slot = {leader.id: traj.target[:, traj.column(leader.id), :]}
    by_robot = {g.robot: g for g in gains or ()}
    links = []
    slots: dict[str, SlotDistance] = {}
    for rid in scenario.chain_order():  # each robot after its predecessor
        r = scenario.robot(rid)
        if r.is_leader:
            continue
        i, j = traj.column(r.id), traj.column(r.follows)
        slot[r.id] = slot[r.follows] + traj.offset[:, i, :]
        dist = norms(traj.state[:, i, :2] - slot[r.id])
        g = by_robot.get(r.id)
        links.append(
            StringLink(
                robot=r.id,
                follows=r.follows,  # type: ignore[arg-type]
                peak_error=float(peak[i]),
                steady_error=float(steady[i]),
                peak_ratio=_ratio(float(peak[i]), float(peak[j])),
                steady_ratio=_ratio(float(steady[i]), float(steady[j])),
                certified_gain=None if g is None else g.peak,
                certified_frequency=None if g is None else g.frequency,
                measured_gain=None if g is None else g.measured,
                measured_frequency=None if g is None else g.measured_frequency,
                delay_ticks=0 if g is None else g.delay,
                gain_note="" if g is None else g.note,
            )
        )
        slots[r.id] = SlotDistance(
            peak=float(nanmax(dist)),
            steady=float(nanmax(dist[steady_from:])),
            final=float(dist[-1]),
        )
    peaks = [g.peak for g in gains or () if g.peak is not None]
    measured = [g.measured for g in gains or () if g.measured is not None]
    return StringSection(
        links=links,
        slot_distance=slots,
        chain_certified_gain=max(peaks) if peaks else None,
        chain_measured_gain=max(measured) if measured else None,
    )
