"""The verdict's checks can fail, and a check that was not evaluated is never a pass.

Each tamper test takes a real in-process run, breaks the property a check guards (some
subtly, on leaders and on followers), and expects ``status == "failed"``; the verdict
tests build the summaries that must come out NOT VERIFIED.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from helpers import scenario

from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.inprocess import InProcessRun, run_in_process
from platoon.tools.runner import summarise_in_process
from platoon.tools.verdict import hypotheses
from platoon.tools.verdict.checks import FAILED, NOT_EVALUATED, PASSED, Check, evaluate_robot
from platoon.tools.verdict.summary import DesignInfo, evaluate_run
from platoon.tools.verdict.verdict import MIN_COVERAGE, decide


@pytest.fixture(scope="module")
def case2() -> InProcessRun:
    return run_in_process(scenario("paper-5.2-formation-case2-printed"))


@pytest.fixture(scope="module")
def case2_noise_free() -> InProcessRun:
    return run_in_process(
        scenario("paper-5.2-formation-case2-printed").with_overrides(noise_free=True)
    )


@pytest.fixture(scope="module")
def case41() -> InProcessRun:
    return run_in_process(scenario("paper-4.1-single-printed").with_overrides(noise_free=True))


def _info(run: InProcessRun, robot: str) -> DesignInfo:
    c = run.controllers[robot]
    d = c.design
    return DesignInfo(d.method, d.K, d.P, d.certificate.to_dict(), c.law.declared_law)


def _checks(run: InProcessRun, robot: str, traj: Trajectory | None = None) -> dict[str, Check]:
    traj = traj or run.trajectory
    found = evaluate_robot(run.scenario, traj, robot, _info(run, robot)).checks
    return {c.name: c for c in found}


def _tampered(run: InProcessRun, robot: str, change: Any) -> Trajectory:
    """A copy of the run's trajectory with ``change(error_of_robot, t)`` applied in place."""
    traj = Trajectory(
        **{f: getattr(run.trajectory, f) for f in run.trajectory.__dataclass_fields__}
    )
    traj.error = traj.error.copy()
    change(traj.error[:, traj.column(robot), :], traj.t)
    return traj


@pytest.mark.parametrize("robot", ["leader", "f1", "f2"])
def test_untampered_checks_pass_with_their_limits(case2: InProcessRun, robot: str) -> None:
    for c in _checks(case2, robot).values():
        assert c.status == PASSED, c
        if c.value is not None and c.limit is not None:
            assert c.value <= c.limit


def test_lyapunov_catches_a_slow_one_percent_per_second_growth(case41: InProcessRun) -> None:
    # Far subtler than a jump: from t = 100 s the error grows by 1 %/s instead of decaying.
    def grow(e: np.ndarray, t: np.ndarray) -> None:
        k = int(np.searchsorted(t, 100.0))
        e[k:] = e[k] * np.exp(0.01 * (t[k:] - t[k]))[:, None]

    got = _checks(case41, "leader", _tampered(case41, "leader", grow))
    assert got["lyapunov"].status == FAILED
    assert 100.0 < got["lyapunov"].at < 110.0  # caught within 10 s, not at the end


@pytest.mark.parametrize(
    ("robot", "expected"), [("leader", "PASSED"), ("f1", "FAILED"), ("f2", "FAILED")]
)
def test_a_smooth_threefold_growth_over_the_last_30_percent(
    case2: InProcessRun, robot: str, expected: str
) -> None:
    # The case: one robot's error grows smoothly to three times itself over the
    # last 30 % of case 2. The theorems allow it while it stays in the certified noise
    # ball, so only the task's requirement can catch it: a follower's (about 8 mm, to
    # 24 mm) breaks the 20 mm tracking requirement; the leader's (0.4 mm, to 1.1 mm)
    # breaks nothing, and the run passes.
    def grow(e: np.ndarray, t: np.ndarray) -> None:
        k = int(0.7 * len(t))
        e[k:] = e[k:] * (1.0 + 2.0 * (t[k:] - t[k]) / (t[-1] - t[k]))[:, None]

    scn = case2.scenario
    designs = {r.id: _info(case2, r.id) for r in scn.robots}
    checks, verdict, _, _ = evaluate_run(scn, _tampered(case2, robot, grow), designs)
    theorem = [c for c in checks if c.robot == robot and c.name in ("lyapunov", "noise_bound")]
    assert len(theorem) == 2 and all(c.status == PASSED for c in theorem), theorem
    assert verdict.status == expected, verdict
    if expected == "FAILED":
        assert verdict.failed == ("requirement:tracking",), verdict


def test_frozen_error_is_caught_within_seconds_not_minutes(case41: InProcessRun) -> None:
    def freeze(e: np.ndarray, t: np.ndarray) -> None:
        k = int(np.searchsorted(t, 20.0))
        e[k:] = e[k]

    got = _checks(case41, "leader", _tampered(case41, "leader", freeze))
    assert got["lyapunov"].status == FAILED and got["lyapunov"].at < 25.0
    # The looser sqrt(kappa) envelope, reported in the same check, is exceeded later.
    assert got["lyapunov"].envelope_ratio > 1.0


@pytest.mark.parametrize("robot", ["leader", "f2"])
def test_noise_bound_enforces_the_limit_it_reports(case2: InProcessRun, robot: str) -> None:
    ok = _checks(case2, robot)["noise_bound"]
    assert ok.status == PASSED and ok.value <= ok.limit

    def push(e: np.ndarray, t: np.ndarray) -> None:
        e[-50:, 0] += 1.5 * ok.limit  # outside the printed limit, whatever e was

    bad = _checks(case2, robot, _tampered(case2, robot, push))["noise_bound"]
    assert bad.status == FAILED and bad.value > bad.limit
    # The limit enforced, and printed, is the certificate's noise bound plus the small
    # sampled-data allowance (docs/verdicts.md).
    cert = _info(case2, robot).certificate["noise_bound"]
    assert cert <= bad.limit <= 1.1 * cert


def test_error_times_300_over_the_last_30_percent_fails(case2: InProcessRun) -> None:
    # Once passed (the noise bound was not enforced while "unsettled").
    def scale(e: np.ndarray, t: np.ndarray) -> None:
        e[int(0.7 * e.shape[0]) :] *= 300.0

    for robot in ("leader", "f1", "f2"):
        got = _checks(case2, robot, _tampered(case2, robot, scale))
        assert got["noise_bound"].status == FAILED
        assert got["noise_bound"].at == pytest.approx(0.7 * case2.scenario.sim.duration, abs=0.02)


def test_follower_checks_cover_the_formation_change(case2_noise_free: InProcessRun) -> None:
    # The offsets move until ~20 s; the checks start within the first seconds.
    hyp = hypotheses.evaluate(case2_noise_free.scenario, case2_noise_free.trajectory, "f1")
    assert hyp.windows[0].start * case2_noise_free.scenario.sim.dt < 5.0
    assert _checks(case2_noise_free, "f1")["lyapunov"].status == PASSED

    # ... and they do check it: an error that starts to grow by 30 %/s at t = 5 s (an
    # unstable follower) is caught during the change. (A slower growth hides in the
    # boundary layer's residual ball until it leaves it: docs/verdicts.md.)
    def lag(e: np.ndarray, t: np.ndarray) -> None:
        k = int(np.searchsorted(t, 5.0))
        e[k:] *= np.exp(0.3 * (t[k:] - t[k]))[:, None]

    bad = _checks(case2_noise_free, "f1", _tampered(case2_noise_free, "f1", lag))["lyapunov"]
    assert bad.status == FAILED and bad.at < 20.0, bad


def _saturated(run: InProcessRun, robot: str, k: int) -> Trajectory:
    """The run's trajectory with the request of step ``k`` raised by 1 rad/s (clipped)."""
    traj = Trajectory(
        **{f: getattr(run.trajectory, f) for f in run.trajectory.__dataclass_fields__}
    )
    traj.requested = traj.requested.copy()
    traj.requested[k, traj.column(robot), 1] = traj.cmd[k, traj.column(robot), 1] + 1.0
    return traj


def test_one_saturated_tick_near_the_end_splits_a_window_not_the_verdict(
    case2: InProcessRun,
) -> None:
    # A design without eta promises no input bound: a saturated tick is a gap, not a failure.
    k = case2.trajectory.ticks - 10
    traj = _saturated(case2, "f1", k)
    before = hypotheses.evaluate(case2.scenario, case2.trajectory, "f1")
    after = hypotheses.evaluate(case2.scenario, traj, "f1")
    assert len(after.windows) == len(before.windows) + 1
    assert after.failed["no_saturation"] == before.failed["no_saturation"] + 1
    got = _checks(case2, "f1", traj)
    # The tampered request is not what the world applied: the plant check sees it.
    assert got["plant"].status == FAILED and math.isclose(got["plant"].at, k * 0.01)
    assert all(c.status == PASSED for name, c in got.items() if name != "plant"), got


def test_a_saturation_inside_the_invariant_ellipsoid_fails_the_input_bound(
    case41: InProcessRun,
) -> None:
    # Inside E, Theorem 2 bounds the law's request: one above it is the theorem failing.
    k = case41.trajectory.ticks - 10
    got = _checks(case41, "leader", _saturated(case41, "leader", k))
    assert got["input_bound"].status == FAILED, got["input_bound"]
    assert math.isclose(got["input_bound"].at, k * 0.01)
    assert got["lyapunov"].status == PASSED


def test_input_bound_catches_an_input_above_eta_plus_sigma() -> None:
    run = run_in_process(
        scenario("paper-5.1-formation-case1-printed").with_overrides(noise_free=True)
    )
    ok = _checks(run, "f1")["input_bound"]
    assert ok.status == PASSED
    traj = Trajectory(
        **{f: getattr(run.trajectory, f) for f in run.trajectory.__dataclass_fields__}
    )
    traj.accel = traj.accel.copy()
    traj.accel[15000, traj.column("f1"), 0] += 1.1 * ok.limit
    bad = _checks(run, "f1", traj)["input_bound"]
    assert bad.status == FAILED and math.isclose(bad.at, 150.0)


def test_a_gain_without_alpha_is_checked_at_the_largest_alpha_it_certifies() -> None:
    scn = scenario("paper-5.2-formation-case2-printed")
    robots = tuple(
        r.model_copy(update={"design": r.design.model_copy(update={"alpha": None, "b": None})})
        for r in scn.robots
    )
    summary = summarise_in_process(run_in_process(scn.model_copy(update={"robots": robots})))
    cert = [c for c in summary.checks if c.name == "certificate"]
    assert len(cert) == 3 and all(c.status == PASSED for c in cert), cert
    # The printed gain certifies alpha = 0.04 with b (theory-notes §8): more without b.
    alphas = [float(c.note.split("alpha = ")[1].split(",")[0].split(" ")[0]) for c in cert]
    assert all(a > 0.04 for a in alphas), alphas
    assert any(c.name == "lyapunov" for c in summary.checks)


def test_uncertified_gain_fails_the_run() -> None:
    # The §5.2 gain with Theorem 2's parameters does not certify (theory.md §5).
    scn = scenario("paper-5.2-formation-case2-printed")
    robots = tuple(
        r.model_copy(
            update={
                "design": r.design.model_copy(
                    update={"b": None, "eta": 0.04, "mu1": 4.0, "mu2": 0.3}
                )
            }
        )
        for r in scn.robots
    )
    summary = summarise_in_process(run_in_process(scn.model_copy(update={"robots": robots})))
    assert summary.verdict == "FAILED"
    assert "certificate:leader" in summary.failed_checks


def test_odometry_noise_voids_every_window(case2: InProcessRun) -> None:
    scn: Scenario = case2.scenario
    noisy = scn.model_copy(
        update={
            "sensors": scn.sensors.model_copy(
                update={
                    "heading": scn.sensors.heading.model_copy(
                        update={"dist": "normal", "std": 1e-4}
                    )
                }
            )
        }
    )
    designs = {r.id: _info(case2, r.id) for r in scn.robots}
    checks, verdict, evals, _ = evaluate_run(noisy, case2.trajectory, designs)
    assert verdict.status == "NOT VERIFIED"
    theorem = [c for c in checks if c.name in ("lyapunov", "noise_bound")]
    assert theorem and all(c.status == NOT_EVALUATED for c in theorem)
    assert all(c.status == "not applicable" for c in checks if c.name == "sensors")
    assert all(e.hypotheses.coverage == 0.0 for e in evals.values())
    assert any("odometry failed on 100.0% of the run" in why for why in verdict.reasons)


def _c(status: str, coverage: float = 1.0) -> Check:
    return Check("lyapunov", "r", status, None, None, coverage, "why")


@pytest.mark.parametrize(
    ("checks", "claims", "expected"),
    [
        ([_c(PASSED)], {"r": None}, "PASSED"),
        ([_c(PASSED), _c(FAILED)], {"r": None}, "FAILED"),
        ([_c(PASSED), _c(NOT_EVALUATED, 0.0)], {"r": None}, "NOT VERIFIED"),
        ([_c(FAILED), _c(NOT_EVALUATED, 0.0)], {"r": None}, "FAILED"),
        ([_c(PASSED, MIN_COVERAGE / 2)], {"r": None}, "NOT VERIFIED"),
        ([_c(PASSED, MIN_COVERAGE)], {"r": None}, "PASSED"),
        ([_c(PASSED)], {"r": None, "s": "claims nothing"}, "NOT VERIFIED"),
        ([], {"r": "claims nothing"}, "NOT VERIFIED"),
        ([], {}, "NOT VERIFIED"),
        ([_c(FAILED, MIN_COVERAGE / 10)], {"r": None}, "FAILED"),  # failed is failed
        ([], {"r": None}, "NOT VERIFIED"),  # claims, but nothing was evaluated
    ],
)
def test_verdict_rules(checks: list[Check], claims: dict[str, str | None], expected: str) -> None:
    v = decide(checks, claims)
    assert v.status == expected
    if v.status == "NOT VERIFIED":
        assert v.reasons  # NOT VERIFIED always says why


@pytest.mark.parametrize("seed", range(20))
def test_windows_are_the_maximal_runs_of_true(seed: int) -> None:
    ok = np.random.default_rng(seed).random(200) < 0.8
    got = hypotheses.windows_of(ok)
    rebuilt = np.zeros_like(ok)
    for w in got:
        assert w.steps > 0
        rebuilt[w.start : w.end] = True
        assert (w.start == 0 or not ok[w.start - 1]) and (w.end == ok.size or not ok[w.end])
    assert np.array_equal(rebuilt, ok)


def test_a_follower_whose_published_p_does_not_certify_fails(case2: InProcessRun) -> None:
    # Law (22) uses P in its robust term: the follower's published P must certify.
    good = _info(case2, "f1")
    for P, why in (
        (-good.P, "margin"),
        (np.full((4, 4), np.nan), "margin"),
        (3.0 * np.eye(4), "margin"),
    ):
        bad = DesignInfo(good.method, good.K, P, good.certificate, good.law)
        got = evaluate_robot(case2.scenario, case2.trajectory, "f1", bad).checks
        cert = next(c for c in got if c.name == "certificate")
        assert cert.status == FAILED and why in cert.note, cert
        assert not any(c.name == "lyapunov" for c in got)  # nothing is derived from it


def test_a_leaders_bad_p_is_replaced_by_the_verdicts_own(case41: InProcessRun) -> None:
    # Law (9) does not use P: any P that certifies the claim will do, and the verdict finds one.
    good = _info(case41, "leader")
    bad = DesignInfo(good.method, good.K, np.eye(4), good.certificate, good.law)
    got = {
        c.name: c for c in evaluate_robot(case41.scenario, case41.trajectory, "leader", bad).checks
    }
    assert got["certificate"].status == PASSED and "own search" in got["certificate"].note
    assert got["lyapunov"].status == PASSED


def _exact_v(alpha: float, g: np.ndarray, c: np.ndarray, v0: float, dt: float) -> np.ndarray:
    """The worst case V̇ = −αV + 2g√V + c, integrated with RK4 on 100 substeps a step."""
    out, v, h = [v0], v0, dt / 100

    def f(x: float, k: int) -> float:
        return -alpha * x + 2 * g[k] * math.sqrt(max(x, 0.0)) + c[k]

    for k in range(g.size):
        for _ in range(100):
            k1 = f(v, k)
            k2 = f(v + h / 2 * k1, k)
            k3 = f(v + h / 2 * k2, k)
            k4 = f(v + h * k3, k)
            v += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(v)
    return np.array(out)


@pytest.mark.parametrize("seed", range(6))
def test_comparison_bounds_are_upper_bounds_of_the_worst_case(seed: int) -> None:
    # The bounds of tools/verdict/bounds.py against the worst-case solution itself.
    from platoon.tools.verdict.bounds import LyapunovModel
    from platoon.tools.verdict.hypotheses import Window

    rng = np.random.default_rng(seed)
    n, dt, alpha = 400, 0.01, float(rng.uniform(0.02, 2.0))
    g = rng.uniform(0, 0.05, n) * (rng.random(n) < 0.7)
    c = rng.uniform(0, 1e-3, n) * (rng.random(n) < 0.7)
    if seed == 0:
        g[:] = 0.0  # the exact linear case
    model = LyapunovModel(np.eye(4), alpha, c, g, 0.0, 1.0, 1.0, ())
    v0 = float(rng.uniform(1e-4, 1.0))
    exact = _exact_v(alpha, g, c, v0, dt)
    whole = model.comparison(Window(0, n), v0, dt)
    assert np.all(whole >= exact * (1 - 1e-9))
    step = model.step(np.arange(n), np.sqrt(exact[:-1]), dt) ** 2
    assert np.all(step >= exact[1:] * (1 - 1e-9))
    carried = model.carry(0, n, math.sqrt(v0), dt) ** 2
    assert np.all(carried >= exact[1:] * (1 - 1e-9))
    if seed == 0:  # tight where the linear comparison is exact
        np.testing.assert_allclose(whole, exact, rtol=1e-9)
    # x* is invariant: from sqrt(V) = x*_k, the worst case does not leave it over step k.
    xs = model.invariant(slice(0, n))
    for k in rng.choice(n, 20, replace=False):
        nxt = _exact_v(alpha, g[k : k + 1], c[k : k + 1], float(xs[k]) ** 2, dt)[-1]
        assert nxt <= xs[k] ** 2 * (1 + 1e-9)
