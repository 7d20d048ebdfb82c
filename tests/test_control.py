"""Control-law properties: the (a, ω) map, the leader law, the follower law."""

from __future__ import annotations

import math

import numpy as np
import pytest

from platoon.agents.control import FollowerLaw, LeaderLaw, cartesian_to_unicycle, effective_speed
from platoon.agents.offsets import Constant
from platoon.agents.references import Ramp
from platoon.protocol.errors import PlatoonDimensionError
from platoon.protocol.messages import Measurement

K = np.array([[-1.0, 0.0, -1.5, 0.0], [0.0, -1.0, 0.0, -1.5]])


def _m(theta: float, v: float) -> np.ndarray:
    return np.array(
        [[math.cos(theta), -v * math.sin(theta)], [math.sin(theta), v * math.cos(theta)]]
    )


@pytest.mark.parametrize("theta", [0.0, 0.7, -2.0, math.pi])
@pytest.mark.parametrize("v", [0.3, -0.4, 1.5])
def test_map_inverts_m_above_v_min(theta: float, v: float) -> None:
    u = np.array([0.2, -0.7])
    a, w = cartesian_to_unicycle(u[0], u[1], theta, v, v_min=0.05)
    assert _m(theta, v) @ np.array([a, w]) == pytest.approx(u, abs=1e-12)


def test_map_at_rest_is_finite_and_uses_v_min() -> None:
    # det M = v = 0: the map divides by v_min with sign(0) = +1.
    a, w = cartesian_to_unicycle(0.0, 1.0, 0.0, 0.0, v_min=0.05)
    assert a == 0.0
    assert w == pytest.approx(1.0 / 0.05)
    assert effective_speed(0.0, 0.05) == 0.05
    assert effective_speed(-0.0, 0.05) == 0.05
    assert effective_speed(-0.01, 0.05) == -0.05
    assert effective_speed(0.2, 0.05) == 0.2


def test_map_then_world_saturation() -> None:
    # The map itself never clips: saturation belongs to the world (theory.md §1).
    _, w = cartesian_to_unicycle(0.0, 10.0, 0.0, 0.0, v_min=0.05)
    assert w == pytest.approx(200.0)


def test_leader_law_zero_error_gives_feedforward() -> None:
    ref = Ramp(start=(0.0, 0.0), velocity=(0.4, 0.4))
    law = LeaderLaw(K, ref, dt=0.01, v_min=0.05)
    k = 100
    t = k * 0.01
    meas = Measurement(
        k=k,
        robot="leader",
        pos=(0.4 * t, 0.4 * t),
        vel=(0.4, 0.4),
        theta=math.pi / 4,
        v=0.4 * math.sqrt(2),
    )
    cmd = law.step(meas)
    assert cmd.u_fb == pytest.approx((0.0, 0.0), abs=1e-15)
    assert (cmd.a, cmd.omega) == pytest.approx((0.0, 0.0), abs=1e-15)


def test_leader_law_is_u_equals_plus_Ke() -> None:
    ref = Ramp(start=(0.0, 0.0), velocity=(0.0, 0.0))
    law = LeaderLaw(K, ref, dt=0.01, v_min=0.05)
    meas = Measurement(k=0, robot="leader", pos=(1.0, -2.0), vel=(0.5, 0.1), theta=0.3, v=0.5)
    cmd = law.step(meas)
    assert np.array(cmd.u_fb) == pytest.approx(K @ np.array([1.0, -2.0, 0.5, 0.1]))


def _follower(sigma: float, rho: float = 1e-3) -> FollowerLaw:
    P = np.diag([2.0, 2.0, 1.0, 1.0])
    P[0, 2] = P[2, 0] = P[1, 3] = P[3, 1] = 0.3
    return FollowerLaw(
        K, P, sigma=sigma, rho=rho, offset=Constant(value=(-1.0, 0.0)), dt=0.01, v_min=0.05
    )


def test_follower_sigma_zero_is_linear() -> None:
    law = _follower(sigma=0.0)
    meas = Measurement(k=0, robot="f1", pos=(-0.8, 0.1), vel=(0.05, 0.0), theta=0.0, v=0.3)
    cmd = law.step(meas)
    e = np.array([0.2, 0.1, 0.05, 0.0])
    assert np.array(cmd.u) == pytest.approx(K @ e)


def test_follower_robust_term_has_norm_sigma_outside_layer() -> None:
    law = _follower(sigma=0.05)
    meas = Measurement(k=0, robot="f1", pos=(-0.8, 0.1), vel=(0.05, 0.0), theta=0.0, v=0.3)
    cmd = law.step(meas)
    robust = np.array(cmd.u) - np.array(cmd.u_fb)
    assert np.linalg.norm(robust) == pytest.approx(0.05)
    e = np.array([0.2, 0.1, 0.05, 0.0])
    w = law_BtP(law) @ e
    assert np.dot(robust, w) < 0  # it opposes B^T P e


def law_BtP(law: FollowerLaw) -> np.ndarray:
    return np.array(law.BtP)


def test_follower_boundary_layer_is_continuous() -> None:
    # Across ||B^T P e|| = rho the robust term must not jump.
    rho = 1e-3
    law = _follower(sigma=0.05, rho=rho)
    BtP = law_BtP(law)
    direction = np.array([1.0, 0.5, 0.2, -0.1])
    scale = rho / np.linalg.norm(BtP @ direction)
    robust = []
    for s in (scale * (1 - 1e-9), scale * (1 + 1e-9)):
        e = direction * s
        meas = Measurement(
            k=0, robot="f1", pos=(e[0] - 1.0, e[1]), vel=(e[2], e[3]), theta=0.0, v=0.3
        )
        cmd = law.step(meas)
        robust.append(np.array(cmd.u) - np.array(cmd.u_fb))
    assert np.linalg.norm(robust[0] - robust[1]) < 1e-9
    assert np.linalg.norm(robust[0]) == pytest.approx(0.05, rel=1e-6)


def test_bad_gain_shape_named() -> None:
    with pytest.raises(PlatoonDimensionError, match="K must be 2x4"):
        LeaderLaw(
            np.zeros((4, 2)), Ramp(start=(0.0, 0.0), velocity=(0.0, 0.0)), dt=0.01, v_min=0.05
        )
