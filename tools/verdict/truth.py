"""The true errors of a run: what every check is computed on (docs/outputs.md).

The controllers only ever see the noisy error ``ẽ = e + δ``; the verdict judges the true one,
computed from the true states after the run (or from a log's ``state`` messages).
"""

from __future__ import annotations

import numpy as np

from platoon.agents.offsets import make_offset
from platoon.agents.references import make_reference
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory

__all__ = ["fill_true_errors"]


def fill_true_errors(scenario: Scenario, traj: Trajectory) -> None:
    """Compute the true errors, targets, offsets and Cartesian accelerations of a run.

    The error is the one the robot's law regulates (theory.md §3, §4), evaluated on
    the true states rather than the noisy measurements. For a follower with offset
    feed-forward the velocity error subtracts ``ḋ``, as its law does.
    """
    state = traj.state
    x, y, th, v = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    vx = v * np.cos(th)
    vy = v * np.sin(th)
    for i, robot in enumerate(scenario.robots):
        if robot.is_leader:
            ref = make_reference(robot.reference)
            samples = [ref.sample(float(t)) for t in traj.t]
            p = np.array([s[0] for s in samples])
            pd = np.array([s[1] for s in samples])
            traj.target[:, i] = p
            traj.error[:, i, 0] = x[:, i] - p[:, 0]
            traj.error[:, i, 1] = y[:, i] - p[:, 1]
            traj.error[:, i, 2] = vx[:, i] - pd[:, 0]
            traj.error[:, i, 3] = vy[:, i] - pd[:, 1]
        else:
            j = traj.column(robot.follows)
            off = make_offset(robot.offset)
            samples = [off.sample(float(t)) for t in traj.t]
            d = np.array([s[0] for s in samples])
            dd = np.array([s[1] for s in samples]) if robot.feedforward else np.zeros_like(d)
            traj.offset[:, i] = d
            traj.target[:, i, 0] = x[:, j] + d[:, 0]
            traj.target[:, i, 1] = y[:, j] + d[:, 1]
            traj.error[:, i, 0] = x[:, i] - x[:, j] - d[:, 0]
            traj.error[:, i, 1] = y[:, i] - y[:, j] - d[:, 1]
            traj.error[:, i, 2] = vx[:, i] - vx[:, j] - dd[:, 0]
            traj.error[:, i, 3] = vy[:, i] - vy[:, j] - dd[:, 1]
    a = traj.cmd[..., 0]
    w = traj.cmd[..., 1]
    thk = th[:-1]
    vk = v[:-1]
    traj.accel[..., 0] = a * np.cos(thk) - vk * w * np.sin(thk)
    traj.accel[..., 1] = a * np.sin(thk) + vk * w * np.cos(thk)
