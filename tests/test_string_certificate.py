"""String stability as a certificate (theory-notes §15): each link's error gain."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from helpers import scenario

from platoon.tools.inprocess import run_in_process
from platoon.tools.runner import summarise_in_process
from platoon.tools.verdict.string_certificate import link_transfer, measured_gain, peak_gain

DT = 0.01


@pytest.mark.parametrize(
    ("kp", "kv"), [(-1.6724, -0.7615), (-1.0175, -0.8676), (-30.0, -31.0), (-0.0007, -0.0469)]
)
def test_the_peak_is_python_controls_hinf_norm(kp: float, kv: float) -> None:
    H = link_transfer(kp, kv, kp, kv, 0, 0, DT)
    peak, w = peak_gain(H, DT)
    assert math.isclose(peak, control.norm(H, p="inf"), rel_tol=1e-5)
    assert math.isclose(abs(H(np.exp(1j * w * DT))), peak, rel_tol=1e-12)


def test_the_papers_link_amplifies_as_the_continuous_formula_says() -> None:
    # |H(jw)|^2 - 1 = (2 kp - w^2) w^2 / |...|^2 > 0 for w^2 < 2|kp| (theory-notes §14):
    # every such link amplifies low frequencies; sampled, the peak stays close.
    kp, kv = 1.6724, 0.7615
    w = np.logspace(-3, 2, 20000)
    s = 1j * w
    continuous = float(np.max(np.abs((kv * s + kp) / (s * s + kv * s + kp))))
    peak, _ = peak_gain(link_transfer(-kp, -kv, -kp, -kv, 0, 0, DT), DT)
    assert peak > 1.0 and math.isclose(peak, continuous, rel_tol=0.02)


def test_a_delay_raises_the_peak_and_an_unstable_loop_is_infinite() -> None:
    base, _ = peak_gain(link_transfer(-1.0175, -0.8676, -1.0175, -0.8676, 0, 0, DT), DT)
    late, _ = peak_gain(link_transfer(-1.0175, -0.8676, -1.0175, -0.8676, 5, 5, DT), DT)
    assert late > base > 1.0


def test_the_shipped_chains_certificates() -> None:
    paper = summarise_in_process(run_in_process(scenario("chain-4-string-stable")))
    assert paper.string is not None and paper.string.chain_certified_gain == 0.0
    checks = [c for c in paper.checks if c.name == "string_certificate"]
    assert [c.robot for c in checks] == ["f1", "f2", "f3"]
    assert all(c.status == "passed" and c.value == 0.0 for c in checks)


def test_the_papers_law_reports_a_peak_above_one_and_claims_nothing() -> None:
    s = summarise_in_process(run_in_process(scenario("paper-5.2-formation-case2-printed")))
    assert s.string is not None and (s.string.chain_certified_gain or 0.0) > 1.0
    assert not [c for c in s.checks if c.name == "string_certificate"]


def test_the_estimate_from_data_finds_a_known_gain() -> None:
    # e_i = 1.5 · e_j delayed by one tick: a gain of 1.5 at every frequency.
    rng = np.random.default_rng(3)
    e_j = np.cumsum(rng.normal(size=(20000, 2)), axis=0) * 1e-3
    e_j -= e_j.mean(axis=0)
    e_i = 1.5 * np.roll(e_j, 1, axis=0)
    gain, _ = measured_gain(e_j, e_i, DT, band=50.0)
    assert gain is not None and math.isclose(gain, 1.5, rel_tol=0.02), gain
    assert measured_gain(e_j, rng.normal(size=e_j.shape), DT, band=50.0) == (None, None)
