"""Tests of platoon.agents.lmi with the real cvxpy + Clarabel stack (no mocks).

Every assertion is a property recomputed here from the returned ``K`` and ``P``
(``R = P^{-1}``, ``S = K R``), not a number copied from a run. The only numbers taken from
elsewhere are the ones theory.md marks as checked (§3 noise design, §5 printed gains).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg

from platoon.agents import lmi
from platoon.agents.lmi import (
    Certificate,
    GainResult,
    as_matrix,
    design_decay,
    design_from_spec,
    design_input_bound,
    design_noise,
    ellipsoid_level,
    gain_from_lyapunov,
    verify_gain,
)
from platoon.protocol.errors import (
    DesignError,
    InfeasibleDesignError,
    PlatoonDimensionError,
    ScenarioError,
)
from platoon.protocol.scenario import Design, parse_design

# Model written out again, independently of the module under test (theory.md §3).
A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=float)
B = np.array([[0, 0], [0, 0], [1, 0], [0, 1]], dtype=float)
I2, I4 = np.eye(2), np.eye(4)

# §4.1 / §5.1 parameters (theory.md §5) and the noise of §4.1: U(0, 2e-5) on each position
# and U(0, 1e-3) on each velocity component, so max ||delta||^2 = 2(2e-5)^2 + 2(1e-3)^2.
ALPHA, ETA, MU1, MU2, B_NOISE = 0.04, 0.04, 4.0, 0.3, 1.55
DELTA_E = 2 * (2e-5) ** 2 + 2 * (1e-3) ** 2
RNG_SEED = 20240611


def gain(kp: float, kv: float) -> list[list[float]]:
    """The paper's diagonal gain structure ``[[kp, 0, kv, 0], [0, kp, 0, kv]]``."""
    return [[kp, 0.0, kv, 0.0], [0.0, kp, 0.0, kv]]


PRINTED_41 = gain(-0.0007, -0.0469)
PRINTED_51 = gain(-0.0007, -0.0420)
PRINTED_52 = gain(-1.6724, -0.7615)


# --------------------------------------------------------------------------- helpers


def lam_min(x: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (x + x.T))[0])


def margins_from(
    K: np.ndarray,
    P: np.ndarray,
    *,
    alpha: float,
    eta: float | None = None,
    mu1: float | None = None,
    mu2: float | None = None,
    b: float | None = None,
) -> dict[str, float]:
    """Smallest eigenvalue of every matrix that must be positive definite."""
    R = np.linalg.inv(P)
    S = K @ R
    decay = R @ A.T + A @ R + S.T @ B.T + B @ S + alpha * R
    out = {"R_pos": lam_min(R), "decay": lam_min(-decay)}
    if eta is not None:
        D = np.diag([mu1**2, mu1**2, mu2**2, mu2**2])
        out["input_bound"] = lam_min(np.block([[eta**2 * R, S.T], [S, I2]]))
        out["box"] = lam_min(R - 4 * D)
    if b is not None:
        out["noise"] = lam_min(-np.block([[decay, B @ S], [S.T @ B.T, -b * R]]))
    return out


def achieved_decay_rate(K: np.ndarray, P: np.ndarray) -> float:
    """-lambda_max(P^{-1/2} (A_cl' P + P A_cl) P^{-1/2}) via an explicit square root."""
    a_cl = A + B @ K
    w, v = np.linalg.eigh(P)
    p_inv_half = v @ np.diag(w**-0.5) @ v.T
    q = p_inv_half @ (a_cl.T @ P + P @ a_cl) @ p_inv_half
    return -float(np.linalg.eigvalsh(0.5 * (q + q.T))[-1])


def assert_certified(result: GainResult, **params: float | None) -> None:
    """The result's gain satisfies every requested LMI by our own eigenvalue check."""
    K, P = result.K, result.P
    alpha = params["alpha"]
    assert result.certificate.certified
    assert result.certificate.p_source == "lmi"
    assert np.allclose(P, P.T)
    margins = margins_from(K, P, **params)
    assert all(v > 0 for v in margins.values()), margins
    assert set(margins) == set(result.certificate.lmi_margins)
    eig = np.linalg.eigvals(A + B @ K)
    assert eig.real.max() < 0  # Hurwitz
    # Decay of V at alpha means ||e|| decays at alpha/2: every pole left of -alpha/2.
    assert eig.real.max() < -alpha / 2
    assert achieved_decay_rate(K, P) >= alpha - 1e-7
    assert result.certificate.decay_rate == pytest.approx(achieved_decay_rate(K, P), abs=1e-8)
    assert result.certificate.kappa == pytest.approx(np.linalg.cond(P), rel=1e-6)


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def decay_result() -> GainResult:
    return design_decay(ALPHA)


@pytest.fixture(scope="module")
def input_bound_result() -> GainResult:
    return design_input_bound(ALPHA, ETA, MU1, MU2)


@pytest.fixture(scope="module")
def input_bound_noise_result() -> GainResult:
    return design_input_bound(ALPHA, ETA, MU1, MU2, b=B_NOISE, delta_e=DELTA_E)


@pytest.fixture(scope="module")
def noise_result() -> GainResult:
    return design_noise(ALPHA, B_NOISE, delta_e=DELTA_E)


# --------------------------------------------------------------------------- model


def test_model_matrices_match_theory_and_are_read_only() -> None:
    np.testing.assert_array_equal(lmi.A, A)
    np.testing.assert_array_equal(lmi.B, B)
    with pytest.raises(ValueError):
        lmi.A[0, 0] = 1.0


# --------------------------------------------------------------------------- designs


@pytest.mark.parametrize("alpha", [0.04, 0.5, 2.0])
def test_decay_design_satisfies_theorem_1(alpha: float) -> None:
    result = design_decay(alpha)
    assert result.method == "decay"
    assert_certified(result, alpha=alpha)


def test_decay_design_gains_are_moderate(decay_result: GainResult) -> None:
    # min ||S||_2 with R >= I bounds ||K||_2 by ||S||_2; for alpha = 0.04 the gains must be
    # of the order of the time scales alpha (velocity) and alpha^2 (position), not ~1.
    K = decay_result.K
    assert np.linalg.norm(K, 2) < 0.1
    # The decay design is the least-gain one: a unit-normalised R with ||S|| this small
    # cannot be beaten by the noise design's gain.
    assert np.linalg.norm(K, 2) < np.linalg.norm(design_noise(ALPHA, B_NOISE).K, 2)


def test_lyapunov_function_decays_along_trajectories(decay_result: GainResult) -> None:
    K, P = decay_result.K, decay_result.P
    a_cl = A + B @ K
    rng = np.random.default_rng(RNG_SEED)
    for e0 in rng.normal(size=(5, 4)):
        v0 = e0 @ P @ e0
        for t in (1.0, 10.0, 50.0):
            e = scipy.linalg.expm(a_cl * t) @ e0
            assert e @ P @ e <= math.exp(-ALPHA * t) * v0 * (1 + 1e-9)


def test_input_bound_design_satisfies_theorem_2(input_bound_result: GainResult) -> None:
    assert input_bound_result.method == "input-bound"
    assert_certified(input_bound_result, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2)


def test_input_bound_holds_on_the_box(input_bound_result: GainResult) -> None:
    K, P = input_bound_result.K, input_bound_result.P
    half = np.array([MU1, MU1, MU2, MU2])
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4)).reshape(4, -1).T * half
    rng = np.random.default_rng(RNG_SEED)
    inside = rng.uniform(-1.0, 1.0, size=(2000, 4)) * half
    for e in np.vstack([corners, inside]):
        level = ellipsoid_level(P, e)
        assert level == pytest.approx(e @ P @ e)
        assert level <= 1.0  # the box lies in E = {e' R^-1 e <= 1}
        assert np.linalg.norm(K @ e) < ETA
    # ||K e|| < eta on the whole ellipsoid: max over E of ||K e||^2 is lambda_max(K R K').
    R = np.linalg.inv(P)
    assert math.sqrt(np.linalg.eigvalsh(K @ R @ K.T)[-1]) < ETA


def test_input_bound_holds_along_trajectories_from_the_corners(
    input_bound_result: GainResult,
) -> None:
    # E is invariant, so ||u_fb(t)|| = ||K e(t)|| < eta for all t (theory.md §3, Theorem 2).
    K = input_bound_result.K
    a_cl = A + B @ K
    half = np.array([MU1, MU1, MU2, MU2])
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4)).reshape(4, -1).T * half
    step = scipy.linalg.expm(a_cl * 2.0)
    for e in corners:
        for _ in range(200):  # 400 s, ~8 time constants of V
            assert np.linalg.norm(K @ e) < ETA
            e = step @ e


def test_input_bound_design_with_noise_lmi(input_bound_noise_result: GainResult) -> None:
    result = input_bound_noise_result
    assert_certified(result, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2, b=B_NOISE)
    cert = result.certificate
    assert cert.noise_bound == pytest.approx(
        math.sqrt(B_NOISE / ALPHA * np.linalg.cond(result.P) * DELTA_E), rel=1e-6
    )
    # Minimising kappa must do better than the max-margin point without b.
    plain = design_input_bound(ALPHA, ETA, MU1, MU2)
    assert cert.kappa < np.linalg.cond(plain.P)


def test_noise_design_reproduces_theory_md(noise_result: GainResult) -> None:
    assert noise_result.method == "noise"
    assert_certified(noise_result, alpha=ALPHA, b=B_NOISE)
    cert = noise_result.certificate
    K = noise_result.K
    # theory.md §3 (checked): kappa ~ 1.04 and K ~ [[-1.02, 0, -1.05, 0], [0, -1.02, 0, -1.05]].
    assert cert.kappa == pytest.approx(1.04, abs=0.005)
    np.testing.assert_allclose(K[[0, 0, 1, 1], [1, 3, 0, 2]], 0.0, atol=1e-6)  # decoupled
    np.testing.assert_allclose(K[1, [1, 3]], K[0, [0, 2]], atol=1e-6)  # same gain per axis
    assert K[0, 0] == pytest.approx(-1.02, abs=0.05)
    # The kappa-optimal set is a segment (k_v from about -2.7 to -0.4 at kappa*), so k_v
    # depends on the solver's tie-break: only a loose comparison is meaningful.
    assert K[0, 2] == pytest.approx(-1.05, abs=0.25)


def test_noise_bound_formula(noise_result: GainResult) -> None:
    cert = noise_result.certificate
    kappa = np.linalg.cond(np.linalg.inv(noise_result.P))
    assert cert.noise_bound == pytest.approx(math.sqrt(B_NOISE / ALPHA * kappa * DELTA_E), rel=1e-6)
    assert design_noise(ALPHA, B_NOISE, delta_e=0.0).certificate.noise_bound == 0.0
    assert design_noise(ALPHA, B_NOISE).certificate.noise_bound is None


def test_noise_lmi_is_lemma_1_inequality(noise_result: GainResult) -> None:
    # V' + alpha V - b delta' P delta < 0 for all (e, delta) != 0, with
    # V' = 2 e' P ((A + BK) e + B K delta): the congruence of theory.md §3 undone.
    K, P = noise_result.K, noise_result.P
    a_cl = A + B @ K
    rng = np.random.default_rng(RNG_SEED)
    for e, delta in rng.normal(size=(2000, 2, 4)):
        v_dot = 2 * e @ P @ (a_cl @ e + B @ K @ delta)
        assert v_dot + ALPHA * (e @ P @ e) - B_NOISE * (delta @ P @ delta) < 0


def test_infeasible_input_bound_names_the_parameters() -> None:
    with pytest.raises(InfeasibleDesignError, match=r"eta=0\.001, mu1=4, mu2=0\.3") as info:
        design_input_bound(ALPHA, 0.001, MU1, MU2)
    assert "alpha=0.04" in str(info.value)
    assert isinstance(info.value, DesignError)


def test_infeasible_noise_design_names_the_parameters() -> None:
    # For alpha = 2 the term (1/b) B K R K' B' of the noise LMI cannot be paid for.
    with pytest.raises(InfeasibleDesignError, match=r"alpha=2, b=1\.55"):
        design_noise(2.0, B_NOISE)


# --------------------------------------------------------------------------- printed gains


@pytest.mark.parametrize("printed", [PRINTED_41, PRINTED_51], ids=["sec4.1", "sec5.1"])
def test_printed_gains_certify_under_theorem_2(printed: list[list[float]]) -> None:
    result = verify_gain(printed, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2)
    assert result.method == "gain"
    np.testing.assert_array_equal(result.K, np.array(printed))
    assert_certified(result, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2)


def test_printed_sec52_gain_fails_theorem_2() -> None:
    result = verify_gain(PRINTED_52, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2)
    cert = result.certificate
    assert not cert.certified
    assert min(cert.lmi_margins.values()) < 0
    assert "NOT certified" in cert.message
    # Its gain is far too large for eta: on the box corner alone ||K e|| >> eta.
    assert np.linalg.norm(result.K @ np.array([MU1, MU1, MU2, MU2])) > ETA
    # P then comes from the Lyapunov equation.
    assert cert.p_source == "lyapunov"
    a_cl = A + B @ result.K
    np.testing.assert_allclose(a_cl.T @ result.P + result.P @ a_cl, -I4, atol=1e-9)


def test_verify_with_noise_lmi_reports_the_bound() -> None:
    result = verify_gain(
        PRINTED_41, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2, b=B_NOISE, delta_e=DELTA_E
    )
    assert_certified(result, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2, b=B_NOISE)
    assert result.certificate.noise_bound == pytest.approx(
        math.sqrt(B_NOISE / ALPHA * np.linalg.cond(result.P) * DELTA_E), rel=1e-6
    )


@pytest.mark.parametrize(
    ("kp", "kv"), [(-1.0, -2.0), (-0.01, -0.2), (-0.0003, -0.04), (-0.0001, -0.02)]
)
def test_verify_decay_matches_spectral_abscissa(kp: float, kv: float) -> None:
    # R A_cl' + A_cl R + alpha R < 0 has a solution R > 0 iff A_cl + alpha/2 I is Hurwitz.
    K = np.array(gain(kp, kv))
    abscissa = np.linalg.eigvals(A + B @ K).real.max()
    assert abs(abscissa + ALPHA / 2) > 1e-3, "test gain too close to the boundary"
    result = verify_gain(K, alpha=ALPHA)
    assert result.certificate.certified == (abscissa < -ALPHA / 2)
    if result.certificate.certified:
        assert_certified(result, alpha=ALPHA)


def test_verify_unstable_gain_is_a_result_not_an_error() -> None:
    result = verify_gain(gain(0.1, -0.5), alpha=ALPHA)
    cert = result.certificate
    assert not cert.certified
    assert cert.p_source == "none"
    assert np.isnan(result.P).all()
    assert cert.spectral_abscissa > 0
    assert cert.decay_rate is None
    json.dumps(result.to_dict(), allow_nan=False)


# --------------------------------------------------------------------------- Lyapunov gains


def test_gain_from_lyapunov_solves_the_equation() -> None:
    result = gain_from_lyapunov(PRINTED_52)
    K, P = result.K, result.P
    a_cl = A + B @ K
    np.testing.assert_allclose(a_cl.T @ P + P @ a_cl, -I4, atol=1e-10)
    assert lam_min(P) > 0
    cert = result.certificate
    assert cert.certified
    assert cert.p_source == "lyapunov"
    assert cert.alpha is None
    assert cert.decay_rate == pytest.approx(achieved_decay_rate(K, P), abs=1e-10)
    # V decays at most twice as fast as the slowest mode.
    assert cert.decay_rate <= -2 * cert.spectral_abscissa + 1e-12


@pytest.mark.parametrize("K", [np.zeros((2, 4)), gain(0.1, -0.5), gain(-1.0, 0.5)])
def test_gain_from_lyapunov_rejects_non_hurwitz(K: object) -> None:
    with pytest.raises(DesignError, match=r"not Hurwitz.*eigenvalues"):
        gain_from_lyapunov(K)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "bad", [np.zeros((4, 2)), np.zeros(8), [[1.0, 2.0], [3.0]], "gain", np.full((2, 4), np.nan)]
)
def test_bad_gain_raises_dimension_error_naming_k(bad: object) -> None:
    with pytest.raises(PlatoonDimensionError, match=r"\bK\b"):
        verify_gain(bad, alpha=ALPHA)
    with pytest.raises(PlatoonDimensionError, match=r"\bK\b"):
        gain_from_lyapunov(bad)


def test_as_matrix_names_matrix_and_shapes() -> None:
    with pytest.raises(PlatoonDimensionError, match=r"P has shape \(3, 3\), expected \(4, 4\)"):
        as_matrix(np.eye(3), (4, 4), "P")
    out = as_matrix([[1, 2], [3, 4]], (2, 2), "X")
    assert out.dtype == np.float64
    with pytest.raises(PlatoonDimensionError, match=r"\be\b"):
        ellipsoid_level(np.eye(4), [1.0, 2.0])


@pytest.mark.parametrize("alpha", [0.0, -1.0, math.nan, math.inf, "0.04", True, None])
def test_bad_alpha_raises_design_error(alpha: object) -> None:
    with pytest.raises(DesignError, match="alpha"):
        design_decay(alpha)  # type: ignore[arg-type]


def test_partial_theorem_2_parameters_are_rejected() -> None:
    with pytest.raises(DesignError, match="eta, mu1 and mu2"):
        verify_gain(PRINTED_41, alpha=ALPHA, eta=ETA)


def test_bad_margin_and_delta_e_are_rejected() -> None:
    with pytest.raises(DesignError, match="margin"):
        design_decay(ALPHA, margin=0.0)
    with pytest.raises(DesignError, match="delta_e"):
        design_noise(ALPHA, B_NOISE, delta_e=-1.0)


# --------------------------------------------------------------------------- results


def test_results_are_frozen_and_json_friendly(input_bound_result: GainResult) -> None:
    result = input_bound_result
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.method = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        result.K[0, 0] = 1.0
    data = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    np.testing.assert_allclose(np.array(data["K"]), result.K)
    np.testing.assert_allclose(np.array(data["P"]), result.P)
    cert = data["certificate"]
    eig = np.array(cert["closed_loop_eigenvalues"])
    assert eig.shape == (4, 2)
    np.testing.assert_allclose(
        np.sort_complex(eig[:, 0] + 1j * eig[:, 1]),
        np.sort_complex(np.linalg.eigvals(A + B @ result.K)),
        atol=1e-12,
    )
    assert cert["certified"] is True
    assert cert["alpha"] == ALPHA and cert["eta"] == ETA
    assert set(cert["lmi_margins"]) == {"R_pos", "decay", "input_bound", "box"}
    assert cert["solve_time_s"] > 0


def test_public_docstrings_document_every_parameter() -> None:
    for name in lmi.__all__:
        obj = getattr(lmi, name)
        if not callable(obj) or isinstance(obj, type):
            continue
        doc = inspect.getdoc(obj) or ""
        for param in inspect.signature(obj).parameters:
            assert param in doc, f"{name}: parameter {param!r} is not documented"
    for cls in (Certificate, GainResult):
        doc = inspect.getdoc(cls) or ""
        for f in dataclasses.fields(cls):
            assert f.name in doc, f"{cls.__name__}: field {f.name!r} is not documented"


# --------------------------------------------------------------------------- dispatch


def spec(method: str, **fields: object) -> Design:
    """A design table validated as a scenario's is (the only validation of a spec)."""
    return parse_design({"method": method, **fields})


def test_design_from_spec_dispatches_each_method() -> None:
    decay = design_from_spec(spec("decay", alpha=ALPHA), delta_e=DELTA_E)
    assert decay.method == "decay"
    assert_certified(decay, alpha=ALPHA)

    noise = design_from_spec(spec("noise", alpha=ALPHA, b=B_NOISE), delta_e=DELTA_E)
    assert noise.method == "noise"
    assert noise.certificate.noise_bound is not None

    bound = design_from_spec(
        spec("input-bound", alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2, margin=2e-9), delta_e=0.0
    )
    assert bound.method == "input-bound"
    assert_certified(bound, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2)

    k_tuple = tuple(tuple(row) for row in PRINTED_52)
    pinned = design_from_spec(spec("gain", K=k_tuple), delta_e=DELTA_E)
    assert pinned.certificate.p_source == "lyapunov" and pinned.certificate.alpha is None

    checked = design_from_spec(
        spec("gain", K=k_tuple, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2), delta_e=DELTA_E
    )
    assert checked.method == "gain" and not checked.certificate.certified

    printed = design_from_spec(
        spec("gain", K=tuple(tuple(r) for r in PRINTED_41), alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2),
        delta_e=DELTA_E,
    )
    assert printed.certificate.certified


def test_input_bound_with_b_designs_the_noise_lmi_jointly() -> None:
    joint = design_from_spec(
        spec("input-bound", alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2, b=B_NOISE), delta_e=DELTA_E
    )
    assert_certified(joint, alpha=ALPHA, eta=ETA, mu1=MU1, mu2=MU2, b=B_NOISE)
    assert joint.certificate.b == B_NOISE and joint.certificate.noise_bound is not None


@pytest.mark.parametrize(
    ("table", "pattern"),
    [
        ({"method": "lqr", "alpha": ALPHA}, r"^design: 'method' must be one of"),
        ({"method": "input-bound", "alpha": ALPHA, "eta": ETA}, r"^design: mu1: required"),
        ({"method": "decay", "alpha": ALPHA, "b": B_NOISE}, r"^design: b: not a key"),
        ({"method": "noise", "alpha": ALPHA, "b": B_NOISE, "K": PRINTED_52}, r"^design: K: not"),
        ({"method": "gain", "K": PRINTED_41, "eta": ETA, "mu1": MU1, "mu2": MU2}, r"alpha: requ"),
        ({"alpha": ALPHA}, r"^design: missing the key 'method'"),
    ],
)
def test_the_schema_rejects_bad_design_tables(table: dict[str, object], pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        parse_design(table)


def test_design_from_spec_takes_only_the_schema_models() -> None:
    with pytest.raises(TypeError, match="not a design spec"):
        design_from_spec(SimpleNamespace(method="decay", alpha=ALPHA), delta_e=0.0)  # type: ignore[arg-type]
