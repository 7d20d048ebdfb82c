"""Property tests for the leader references and the follower offsets.

Every derivative is checked against central finite differences of the quantity it is
the derivative of; the geometric invariants of each curve are checked exactly.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from platoon.agents.offsets import Constant, Exponential, Offset, make_offset
from platoon.agents.references import (
    Circle,
    Lemniscate,
    Ramp,
    Reference,
    Waypoints,
    make_reference,
)
from platoon.protocol.errors import PlatoonDimensionError, ScenarioError
from platoon.protocol.scenario import (
    CircleRef,
    ConstantOffset,
    ExponentialOffset,
    LemniscateRef,
    RampRef,
    WaypointsRef,
)
from platoon.protocol.scenario import Offset as OffsetSpec
from platoon.protocol.scenario import Reference as ReferenceSpec

# Central-difference step. The truncation error is about H²/6·|p'''| (≲ 1e-7 for the
# curves below) and the round-off about 1e-16·|p|/H (≲ 1e-10).
H = 1e-4
FD_RTOL = 1e-6
FD_ATOL = 1e-7

TIMES = (0.0, 0.3, 1.7, 12.5, 40.1, 333.3)

CURVY = ((0.0, 0.0), (1.0, 0.0), (2.0, 1.0), (2.0, 3.0), (0.0, 4.0), (-1.0, 2.5))

CLOSED_FORM: dict[str, Reference] = {
    "circle-paper": Circle(center=(0.0, 0.0), radius=2.0, omega=0.025, phase=0.0),
    "circle-cw": Circle(center=(1.0, -3.0), radius=0.7, omega=-1.3, phase=2.0),
    "ramp-paper": Ramp(start=(0.0, 0.0), velocity=(0.4, 0.4)),
    "ramp": Ramp(start=(-1.0, 2.0), velocity=(0.3, -1.1)),
    "lemniscate": Lemniscate(center=(0.5, -0.5), size=2.0, omega=0.4),
    "lemniscate-phase": Lemniscate(center=(0.0, 0.0), size=1.5, omega=-1.3, phase=0.9),
}

WAYPOINTS: dict[str, Waypoints] = {
    "two-points": Waypoints(points=((0.0, 0.0), (3.0, 4.0)), speed=0.5),
    "collinear": Waypoints(points=((0.0, 1.0), (0.5, 2.0), (2.0, 5.0), (2.2, 5.4)), speed=0.8),
    "curvy": Waypoints(points=CURVY, speed=0.5),
    "curvy-fast": Waypoints(points=CURVY, speed=2.0),
}

OFFSETS: dict[str, Offset] = {
    "constant": Constant(value=(1.0, -1.0)),
    "exponential-paper": Exponential(from_=(1.0, -1.0), to=(-1.0, -1.0), rate=1.0),
    "exponential": Exponential(from_=(0.3, 2.0), to=(-1.5, 0.5), rate=0.2),
}


def _waypoint_times(ref: Waypoints) -> list[float]:
    """Times inside and after the path, each at least 100·H away from every knot."""
    knots = np.array(ref.knot_times)
    rng = np.random.default_rng(7)
    candidates = np.concatenate(
        [
            0.5 * (knots[:-1] + knots[1:]),
            rng.uniform(0.0, ref.duration, 20),
            ref.duration + np.array([0.5, 7.0, 100.0]),
        ]
    )
    far = np.min(np.abs(candidates[:, None] - knots[None, :]), axis=1) > 100 * H
    return [float(t) for t in candidates[far]]


def _cases() -> list[tuple[str, Reference | Offset, float]]:
    cases: list[tuple[str, Reference | Offset, float]] = []
    for name, ref in {**CLOSED_FORM, **OFFSETS}.items():
        cases += [(name, ref, t) for t in TIMES]
    for name, wp in WAYPOINTS.items():
        cases += [(name, wp, t) for t in _waypoint_times(wp)]
    return cases


CASES = _cases()
CASE_IDS = [f"{name}-t{t:.3g}" for name, _, t in CASES]


def _sample(obj: Reference | Offset, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p, v, a = obj.sample(t)
    return np.array(p), np.array(v), np.array(a)


# ---------------------------------------------------------------------------
# Derivatives: analytic vs central differences, for every kind


@pytest.mark.parametrize(("name", "obj", "t"), CASES, ids=CASE_IDS)
def test_derivatives_match_central_differences(name: str, obj: Reference, t: float) -> None:
    p_plus, v_plus, _ = _sample(obj, t + H)
    p_minus, v_minus, _ = _sample(obj, t - H)
    _, v, a = _sample(obj, t)
    np.testing.assert_allclose(v, (p_plus - p_minus) / (2 * H), rtol=FD_RTOL, atol=FD_ATOL)
    np.testing.assert_allclose(a, (v_plus - v_minus) / (2 * H), rtol=FD_RTOL, atol=FD_ATOL)


@pytest.mark.parametrize(("name", "obj", "t"), CASES, ids=CASE_IDS)
def test_sample_returns_python_float_pairs(name: str, obj: Reference, t: float) -> None:
    out = obj.sample(t)
    assert len(out) == 3
    for vec in out:
        assert isinstance(vec, tuple) and len(vec) == 2
        assert all(type(x) is float and math.isfinite(x) for x in vec)


def test_references_are_frozen() -> None:
    ref = CLOSED_FORM["circle-paper"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.radius = 3.0  # type: ignore[attr-defined]


# ---------------------------------------------------------------------------
# Closed-form invariants


@pytest.mark.parametrize("name", ["circle-paper", "circle-cw"])
def test_circle_invariants(name: str) -> None:
    ref = CLOSED_FORM[name]
    assert isinstance(ref, Circle)
    c = np.array(ref.center)
    for t in np.linspace(0.0, 500.0, 97):
        p, v, a = _sample(ref, float(t))
        r = p - c
        assert np.linalg.norm(r) == pytest.approx(ref.radius, rel=1e-12)
        assert np.linalg.norm(v) == pytest.approx(abs(ref.omega) * ref.radius, rel=1e-12)
        assert abs(r @ v) <= 1e-12 * ref.radius * np.linalg.norm(v)
        np.testing.assert_allclose(a, -(ref.omega**2) * r, rtol=1e-12, atol=1e-15)
        # Counter-clockwise for omega > 0: the cross product r × v has the sign of omega.
        assert np.sign(r[0] * v[1] - r[1] * v[0]) == np.sign(ref.omega)


def test_circle_paper_start() -> None:
    (x, y), (vx, vy), _ = CLOSED_FORM["circle-paper"].sample(0.0)
    assert (x, y) == (2.0, 0.0)
    assert (vx, vy) == pytest.approx((0.0, 0.05))


@pytest.mark.parametrize("name", ["ramp-paper", "ramp"])
def test_ramp_has_constant_velocity(name: str) -> None:
    ref = CLOSED_FORM[name]
    assert isinstance(ref, Ramp)
    assert ref.sample(0.0)[0] == ref.start
    for t in np.linspace(0.0, 1e4, 33):
        p, v, a = ref.sample(float(t))
        assert v == ref.velocity
        assert a == (0.0, 0.0)
        np.testing.assert_allclose(p, np.add(ref.start, np.multiply(ref.velocity, t)))


@pytest.mark.parametrize("name", ["lemniscate", "lemniscate-phase"])
def test_lemniscate_is_gerono(name: str) -> None:
    ref = CLOSED_FORM[name]
    assert isinstance(ref, Lemniscate)
    a, w = ref.size, abs(ref.omega)
    period = 2 * math.pi / w
    c = np.array(ref.center)
    speeds = []
    for t in np.linspace(0.0, period, 401):
        p, v, _ = _sample(ref, float(t))
        x, y = p - c
        assert x**4 == pytest.approx(a**2 * (x**2 - y**2), abs=1e-12 * a**4)
        assert abs(x) <= a * (1 + 1e-12) and abs(y) <= 0.5 * a * (1 + 1e-12)
        np.testing.assert_allclose(_sample(ref, float(t) + period)[0], p, atol=1e-12 * a)
        speeds.append(np.linalg.norm(v))
    assert max(speeds) <= a * w * math.sqrt(2) * (1 + 1e-12)
    assert min(speeds) >= a * w * math.sqrt(7) / 4 * (1 - 1e-12)


def test_lemniscate_starts_at_crossing_with_default_phase() -> None:
    ref = Lemniscate(center=(0.5, -0.5), size=2.0, omega=0.4)
    p, v, _ = ref.sample(0.0)
    assert p == (0.5, -0.5)
    assert v == pytest.approx((0.8, 0.8))  # along (1, 1)/√2 at speed a·ω·√2


# ---------------------------------------------------------------------------
# Waypoints


@pytest.mark.parametrize("name", list(WAYPOINTS))
def test_waypoints_pass_through_every_point_at_its_chord_length(name: str) -> None:
    ref = WAYPOINTS[name]
    pts = np.array(ref.points)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    np.testing.assert_allclose(np.array(ref.knot_times) * ref.speed, s, rtol=1e-14)
    assert ref.length == pytest.approx(s[-1], rel=1e-14)
    assert ref.duration == pytest.approx(s[-1] / ref.speed, rel=1e-14)
    for q, t_k in zip(pts, ref.knot_times, strict=True):
        np.testing.assert_allclose(ref.sample(t_k)[0], q, atol=1e-12 * (1 + s[-1]))


@pytest.mark.parametrize("name", list(WAYPOINTS))
def test_waypoints_are_c2_across_knots_and_ends(name: str) -> None:
    ref = WAYPOINTS[name]
    eps = 1e-7
    # Across each knot, p, ṗ and p̈ may change only by O(eps); a break in p̈ would be
    # O(speed² · curvature), far above the tolerance.
    tol = 1e-5 * (1 + ref.speed) ** 2
    for t_k in ref.knot_times:
        before, after = _sample(ref, t_k - eps), _sample(ref, t_k + eps)
        for x_minus, x_plus in zip(before, after, strict=True):
            assert np.linalg.norm(x_plus - x_minus) < tol
    # The check is not vacuous: on a curved path the acceleration at inner knots is
    # far from zero (it is zero only at the ends of a natural spline).
    if name.startswith("curvy"):
        inner = [np.linalg.norm(_sample(ref, t)[2]) for t in ref.knot_times[1:-1]]
        assert min(inner) > 1e3 * tol


@pytest.mark.parametrize("name", list(WAYPOINTS))
def test_waypoints_continue_along_end_tangent(name: str) -> None:
    ref = WAYPOINTS[name]
    p_end, v_end, a_end = _sample(ref, ref.duration)
    np.testing.assert_allclose(p_end, ref.points[-1], atol=1e-12)
    assert np.all(a_end == 0.0)
    for t in (ref.duration + 1.0, 1e3, 1e6, 1e9, 1e15):
        p, v, a = _sample(ref, t)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))
        np.testing.assert_array_equal(v, v_end)
        assert np.all(a == 0.0)
        np.testing.assert_allclose(p, p_end + v_end * (t - ref.duration), rtol=1e-12)


def test_collinear_waypoints_have_exactly_constant_speed() -> None:
    ref = WAYPOINTS["collinear"]
    for t in np.linspace(0.0, 1.5 * ref.duration, 101):
        _, v, a = _sample(ref, float(t))
        assert np.linalg.norm(v) == pytest.approx(ref.speed, rel=1e-12)
        assert np.linalg.norm(a) <= 1e-12


def test_waypoints_speed_is_approximately_constant_on_a_circle() -> None:
    angles = np.linspace(0.0, 2 * math.pi, 17)
    ref = Waypoints(points=tuple((2 * math.cos(a), 2 * math.sin(a)) for a in angles), speed=1.0)
    speeds = [np.linalg.norm(_sample(ref, float(t))[1]) for t in np.linspace(0, ref.duration, 801)]
    assert max(abs(s / ref.speed - 1) for s in speeds) < 0.02  # documented: about 1.5 %


# ---------------------------------------------------------------------------
# Offsets


def test_constant_offset() -> None:
    off = Constant(value=[1.0, -1.0])  # type: ignore[arg-type]
    for t in TIMES:
        assert off.sample(t) == ((1.0, -1.0), (0.0, 0.0), (0.0, 0.0))


@pytest.mark.parametrize("name", ["exponential-paper", "exponential"])
def test_exponential_offset_properties(name: str) -> None:
    off = OFFSETS[name]
    assert isinstance(off, Exponential)
    to = np.array(off.to)
    assert off.sample(0.0)[0] == off.from_
    for t in np.linspace(0.0, 10.0 / off.rate, 41):
        d, d_dot, d_ddot = _sample(off, float(t))
        np.testing.assert_allclose(d_dot, -off.rate * (d - to), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(d_ddot, off.rate**2 * (d - to), rtol=1e-12, atol=1e-15)
    d_late, d_dot_late, _ = _sample(off, 50.0 / off.rate)
    np.testing.assert_allclose(d_late, to, atol=1e-15 * (1 + np.abs(to).max()) + 1e-20)
    np.testing.assert_allclose(d_dot_late, 0.0, atol=1e-20)
    assert np.all(np.isfinite(_sample(off, 1e9)))


def test_exponential_offset_matches_paper_section_5_1() -> None:
    off = OFFSETS["exponential-paper"]
    for t in (0.0, 0.5, 2.0, 9.0):
        d, _, _ = off.sample(t)
        assert d == pytest.approx((1 - 2 * (1 - math.exp(-t)), -1.0), abs=1e-15)


# ---------------------------------------------------------------------------
# Factories


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        (
            CircleRef(kind="circle", center=(0, 0), radius=2, omega=0.025, phase=0),
            CLOSED_FORM["circle-paper"],
        ),
        (
            RampRef(kind="ramp", start=(0, 0), velocity=(0.4, 0.4)),
            CLOSED_FORM["ramp-paper"],
        ),
        (
            LemniscateRef(kind="lemniscate", center=(0.5, -0.5), size=2, omega=0.4, phase=0),
            CLOSED_FORM["lemniscate"],
        ),
        (
            WaypointsRef(kind="waypoints", points=tuple(map(tuple, CURVY)), speed=0.5),
            WAYPOINTS["curvy"],
        ),
    ],
    ids=["circle", "ramp", "lemniscate", "waypoints"],
)
def test_make_reference_builds_each_kind(spec: ReferenceSpec, expected: Reference) -> None:
    ref = make_reference(spec)
    assert ref == expected
    for t in (0.0, 3.3):
        assert ref.sample(t) == expected.sample(t)
        assert all(type(x) is float for vec in ref.sample(t) for x in vec)


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        (ConstantOffset(kind="constant", value=(1, -1)), OFFSETS["constant"]),
        (
            ExponentialOffset(kind="exponential", from_=(1, -1), to=(-1, -1), rate=1),
            OFFSETS["exponential-paper"],
        ),
    ],
    ids=["constant", "exponential"],
)
def test_make_offset_builds_each_kind(spec: OffsetSpec, expected: Offset) -> None:
    assert make_offset(spec) == expected


def test_factories_take_only_the_schema_models() -> None:
    # The scenario schema is the one validation of a spec; a look-alike is refused.
    with pytest.raises(TypeError, match="not a reference spec: SimpleNamespace"):
        make_reference(SimpleNamespace(kind="circle", center=(0, 0), radius=1.0, omega=1.0))
    with pytest.raises(TypeError, match="not an offset spec: SimpleNamespace"):
        make_offset(SimpleNamespace(kind="constant", value=(0, 0)))


# ---------------------------------------------------------------------------
# Validation


def _ill_typed(value: object) -> Any:
    """Pass ``value`` on unchecked: these cases feed wrong types on purpose."""
    return value


@pytest.mark.parametrize(
    ("build", "error", "match"),
    [
        (
            lambda: Circle((0, 0), radius=0.0, omega=1, phase=0),
            ScenarioError,
            r"radius must be > 0",
        ),
        (lambda: Circle((0, 0), radius=-1, omega=1, phase=0), ScenarioError, r"radius must be > 0"),
        (
            lambda: Circle((0, 0), 1, omega=math.nan, phase=0),
            ScenarioError,
            r"omega must be finite",
        ),
        (
            lambda: Circle(_ill_typed((0, 0, 0)), 1, 1, 0),
            PlatoonDimensionError,
            r"center must have 2",
        ),
        (
            lambda: Circle(_ill_typed("ab"), 1, 1, 0),
            PlatoonDimensionError,
            r"center must be a pair",
        ),
        (
            lambda: Ramp((0, 0), velocity=_ill_typed((1, "x"))),
            ScenarioError,
            r"velocity\[1\] must be a real",
        ),
        (lambda: Lemniscate((0, 0), size=-2, omega=1), ScenarioError, r"size must be > 0"),
        (lambda: Waypoints(((0, 0),), 1.0), ScenarioError, r"at least 2 points"),
        (lambda: Waypoints(((0, 0), (1, 1), (1, 1)), 1.0), ScenarioError, r"\[1\] and \[2\] coin"),
        (lambda: Waypoints(((0, 0), (1, 1)), 0.0), ScenarioError, r"speed must be > 0"),
        (
            lambda: Waypoints(_ill_typed(((0, 0), (1,))), 1.0),
            PlatoonDimensionError,
            r"points\[1\] must have 2",
        ),
        (lambda: Exponential((0, 0), (1, 1), rate=0.0), ScenarioError, r"rate must be > 0"),
        (lambda: Constant((1, math.inf)), ScenarioError, r"value\[1\] must be finite"),
    ],
)
def test_invalid_parameters_are_rejected_by_name(
    build: Callable[[], object], error: type[Exception], match: str
) -> None:
    with pytest.raises(error, match=match):
        build()
    assert issubclass(error, ValueError)
