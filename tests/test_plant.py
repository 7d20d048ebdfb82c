"""Plant properties: RK4 accuracy, limits and their counts, angle wrapping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from world.plant import Limits, Plant, wrap_angle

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
    assert a.tolist() == [1.0, 0.5]
    assert w.tolist() == [-0.5, 0.1]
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
