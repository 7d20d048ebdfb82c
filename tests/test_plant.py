"""Plant properties: RK4 accuracy, limits and their counts, angle wrapping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from platoon.world.plant import Limits, Plant, unicycle_rhs, wrap_angle, wrap_scalar

WIDE = Limits(accel=10.0, omega=10.0, speed=10.0)


def test_straight_line_is_exact() -> None:
    # With omega = 0 and constant a the motion is a polynomial of degree 2: RK4 is exact.
    plant = Plant(np.array([[0.0, 0.0, math.pi / 4, 0.2]]), WIDE, dt=0.01)
    for _ in range(100):
        plant.step(np.array([0.3]), np.array([0.0]))
    t = 1.0
    dist = 0.2 * t + 0.5 * 0.3 * t**2
    x, y, theta, v = plant.state[0]
    assert x == pytest.approx(dist * math.cos(math.pi / 4), abs=1e-12)
    assert y == pytest.approx(dist * math.sin(math.pi / 4), abs=1e-12)
    assert v == pytest.approx(0.5, abs=1e-12)
    assert theta == pytest.approx(math.pi / 4, abs=1e-15)


def test_circle_fourth_order() -> None:
    # Constant v and omega: a circle of radius v/omega. RK4's global error is O(dt^4).
    def end_error(dt: float) -> float:
        plant = Plant(np.array([[0.0, 0.0, 0.0, 1.0]]), WIDE, dt=dt)
        steps = round(2.0 / dt)
        for _ in range(steps):
            plant.step(np.array([0.0]), np.array([1.0]))
        x, y, _, _ = plant.state[0]
        t = steps * dt
        return math.hypot(x - math.sin(t), y - (1.0 - math.cos(t)))

    e1, e2 = end_error(0.1), end_error(0.05)
    assert e1 < 1e-5
    order = math.log2(e1 / e2)
    assert 3.5 < order < 4.5


def test_saturation_is_applied_and_counted() -> None:
    lim = Limits(accel=1.0, omega=0.5, speed=0.3)
    plant = Plant(np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]), lim, dt=0.1)
    a, w = plant.step(np.array([5.0, 0.5]), np.array([-2.0, 0.1]))
    assert a == [1.0, 0.5]
    assert w == [-0.5, 0.1]
    assert plant.saturations(0).accel == 1 and plant.saturations(0).omega == 1
    assert plant.saturations(1).total == 0
    for _ in range(10):
        plant.step(np.array([5.0, 0.0]), np.array([0.0, 0.0]))
    assert plant.state[0, 3] == pytest.approx(0.3)
    assert plant.saturations(0).speed > 0
    assert abs(plant.state[:, 3]).max() <= lim.speed


@pytest.mark.parametrize("theta", [-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 0.1, -7.0, 100.0])
def test_wrap_angle_range(theta: float) -> None:
    w = float(wrap_angle(np.array(theta)))
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(theta), abs_tol=1e-12)
    assert math.isclose(math.sin(w), math.sin(theta), abs_tol=1e-12)


def test_bad_initial_state_rejected() -> None:
    with pytest.raises(ValueError, match="shape"):
        Plant(np.zeros((2, 3)), WIDE, dt=0.1)
    with pytest.raises(ValueError, match="finite"):
        Plant(np.array([[0.0, np.nan, 0.0, 0.0]]), WIDE, dt=0.1)


def _textbook_rk4(s: list[float], a: float, w: float, h: float) -> list[float]:
    """Classical RK4 on eq. (3), stage by stage, before the speed clip and the wrap."""
    k1 = unicycle_rhs(s, a, w)
    k2 = unicycle_rhs([si + (0.5 * h) * ki for si, ki in zip(s, k1, strict=True)], a, w)
    k3 = unicycle_rhs([si + (0.5 * h) * ki for si, ki in zip(s, k2, strict=True)], a, w)
    k4 = unicycle_rhs([si + h * ki for si, ki in zip(s, k3, strict=True)], a, w)
    return [
        si + (h / 6.0) * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
        for si, c1, c2, c3, c4 in zip(s, k1, k2, k3, k4, strict=True)
    ]


@pytest.mark.parametrize("n", [1, 3, 32])
def test_step_is_bit_identical_to_textbook_rk4(n: int) -> None:
    # Plant.step inlines the RK4 stages and shares stages 2 and 3 (docs/performance.md);
    # it must compute exactly what the stage-by-stage scheme computes, bit for bit,
    # including saturated inputs, clipped speeds and wrapped headings.
    rng = np.random.default_rng(n)
    lim = Limits(accel=1.0, omega=2.0, speed=1.2)
    h = 0.01
    start = rng.uniform(-3.0, 3.0, size=(n, 4))
    start[:, 2] = rng.uniform(3.0, math.pi, size=n)  # near ±π, so headings wrap
    plant = Plant(start, lim, h)
    clipped = wrapped = 0
    for _ in range(3000):
        a = rng.normal(scale=1.5, size=n)
        w = rng.normal(loc=1.0, scale=3.0, size=n)  # turning left on average: wraps
        expect = []
        for row, ai, wi in zip(
            plant.state.tolist(), np.clip(a, -1.0, 1.0), np.clip(w, -2.0, 2.0), strict=True
        ):
            x, y, th, v = _textbook_rk4(row, float(ai), float(wi), h)
            clipped += abs(v) > lim.speed
            wrapped += abs(th) > math.pi
            expect.append([x, y, wrap_angle(th), min(max(v, -lim.speed), lim.speed)])
        plant.step(a, w)
        assert np.array_equal(plant.state, np.array(expect))
    assert clipped > 0 and wrapped > 0  # both branches were exercised


def test_scalar_wrap_is_the_array_wrap_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    special = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -3 * math.pi, 1e300, -1e300, 5e-324]
    theta = np.concatenate([rng.uniform(-40.0, 40.0, 100_000), special])
    scalar = np.array([wrap_scalar(t) for t in theta.tolist()])
    assert np.array_equal(scalar.view(np.int64), wrap_angle(theta).view(np.int64))
