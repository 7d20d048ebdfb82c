"""The ``platoon`` command line, run as a real process the way a user runs it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import SCENARIOS, run_cli

CASE2 = SCENARIOS / "paper-5.2-formation-case2-printed.toml"


def _one_line_error(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    assert lines[0].startswith("platoon: error: ")
    return lines[0]


def _short_case2(tmp_path: Path, duration: float = 3.0) -> Path:
    text = CASE2.read_text().replace("duration = 60.0", f"duration = {duration}")
    path = tmp_path / "case2-short.toml"
    path.write_text(text)
    return path


def test_run_in_process_writes_summary_trajectory_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = run_cli("run", str(CASE2), "--in-process", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "\nPASSED: 20 of 20 checks evaluated, 20 held;" in res.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "in-process" and summary["passed"] is True
    with np.load(out / "trajectory.npz") as z:
        assert z["state"].shape == (summary["ticks"] + 1, 3, 4)
    for png in (
        "paths",
        "velocity_error",
        "position_error",
        "relative_position",
        "control_norm",
        "inputs",
    ):
        assert (out / "plots" / f"{png}.png").stat().st_size > 5000


def test_a_robot_never_under_control_is_named_even_when_the_run_passes(tmp_path: Path) -> None:
    path = _short_case2(tmp_path)
    path.write_text(path.read_text() + '\n[[fault]]\nrobot = "f2"\nkind = "kill"\nstart = 0.0\n')
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(path),
        "--in-process",
        "-q",
        "--no-plots",
        "--out",
        str(tmp_path / "o"),
    )
    warnings = [ln for ln in res.stdout.splitlines() if ln.startswith("WARNING:")]
    assert len(warnings) == 1 and warnings[0].startswith("WARNING: f2 never applied"), res.stdout
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    f2 = summary["robots"]["f2"]
    assert f2["held_ticks"] + f2["braked_ticks"] == summary["ticks"]
    # Without the fault, no warning.
    clean = run_cli(
        "run",
        "--allow-not-verified",
        str(_short_case2(tmp_path)),
        "--in-process",
        "-q",
        "--no-plots",
        "--out",
        str(tmp_path / "c"),
    )
    assert "WARNING" not in clean.stdout


def test_run_seed_override_is_recorded(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(_short_case2(tmp_path, 0.5)),
        "--in-process",
        "--out",
        str(out),
        "--seed",
        "99",
        "--no-plots",
        "-q",
    )
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "summary.json").read_text())["seed"] == 99


def test_failed_check_sets_exit_status_unless_allowed(tmp_path: Path) -> None:
    text = (
        _short_case2(tmp_path, 0.5)
        .read_text()
        .replace("alpha = 0.04, b = 1.6", "alpha = 0.04, eta = 0.04, mu1 = 4, mu2 = 0.3")
    )
    path = tmp_path / "uncertified.toml"
    path.write_text(text)
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(path),
        "--in-process",
        "--out",
        str(tmp_path / "a"),
        "--no-plots",
        "-q",
    )
    assert res.returncode == 1  # --allow-not-verified never lets FAILED through
    assert res.stdout.startswith("FAILED: ")
    assert "  failed: certificate:leader: K does not certify" in res.stdout
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(path),
        "--in-process",
        "--out",
        str(tmp_path / "b"),
        "--no-plots",
        "-q",
        "--allow-failed-checks",
    )
    assert res.returncode == 0


def test_not_verified_has_its_own_exit_status_and_flag(tmp_path: Path) -> None:
    # 2 s of case 2: the followers' windows have barely begun and the noise level sets are
    # not reached, so the claims cannot be evaluated on enough of the run.
    path = _short_case2(tmp_path, 2.0)
    res = run_cli("run", str(path), "--in-process", "--no-plots", "-q", "-o", str(tmp_path / "a"))
    assert res.returncode == 8, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("NOT VERIFIED: ")
    assert any(
        ln.startswith("  not verified: noise_bound:leader not evaluated: V never entered")
        for ln in lines
    )
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["verdict"] == "NOT VERIFIED" and summary["passed"] is False
    assert summary["not_verified"] and summary["failed_checks"] == []
    for flag in ("--allow-not-verified", "--allow-failed-checks"):
        res = run_cli(
            "run", str(path), "--in-process", "--no-plots", "-q", "-o", str(tmp_path / "b"), flag
        )
        assert res.returncode == 0, flag


@pytest.mark.parametrize(
    ("mutation", "expected"),
    [
        (lambda t: t.replace("dt = 0.01", "dt = -0.01"), "sim.dt"),
        (lambda t: t.replace('follows = "f1"', 'follows = "ghost"'), "ghost"),
        (lambda t: t.replace("seed = 7", "seed = 7\nsped = 3"), "sim.sped"),
        (lambda t: t + "\n[[[", "TOML"),
    ],
)
def test_bad_scenario_is_one_line_exit_2(tmp_path: Path, mutation, expected: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(mutation(CASE2.read_text()))
    res = run_cli(
        "run", "--allow-not-verified", str(path), "--in-process", "--out", str(tmp_path / "o")
    )
    assert res.returncode == 2
    line = _one_line_error(res.stderr)
    assert "bad.toml" in line and expected.lower() in line.lower()


def test_missing_scenario_file(tmp_path: Path) -> None:
    res = run_cli("run", "--allow-not-verified", str(tmp_path / "nope.toml"), "--in-process")
    assert res.returncode == 2
    assert "nope.toml" in _one_line_error(res.stderr)


def test_infeasible_design_in_scenario_names_robot(tmp_path: Path) -> None:
    text = _short_case2(tmp_path, 0.5).read_text()
    gain = "K = [[-1.6724, 0.0, -0.7615, 0.0], [0.0, -1.6724, 0.0, -0.7615]], alpha = 0.04, b = 1.6"
    infeasible = 'method = "input-bound", alpha = 0.04, eta = 0.001, mu1 = 4, mu2 = 0.3'
    # Only the first robot (the leader) gets the infeasible design.
    text = text.replace(f'method = "gain", {gain}', infeasible, 1)
    path = tmp_path / "infeasible.toml"
    path.write_text(text)
    res = run_cli(
        "run", "--allow-not-verified", str(path), "--in-process", "--out", str(tmp_path / "o")
    )
    assert res.returncode == 3
    line = _one_line_error(res.stderr)
    assert "leader" in line and "eta" in line


def test_design_input_bound_json() -> None:
    res = run_cli(
        "design",
        "--method",
        "input-bound",
        "--alpha",
        "0.04",
        "--eta",
        "0.04",
        "--mu1",
        "4",
        "--mu2",
        "0.3",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    K, P = np.array(data["K"]), np.array(data["P"])
    assert K.shape == (2, 4) and P.shape == (4, 4)
    cert = data["certificate"]
    assert cert["certified"] is True
    assert min(cert["lmi_margins"].values()) > 0
    assert all(re < 0 for re, _ in cert["closed_loop_eigenvalues"])


def test_design_table_output() -> None:
    res = run_cli(
        "design", "--method", "noise", "--alpha", "0.04", "--b", "1.55", "--delta-e", "2e-6"
    )
    assert res.returncode == 0, res.stderr
    assert "certificate" in res.stdout and "noise_bound" in res.stdout


@pytest.mark.parametrize(
    ("gain", "status"), [("-0.0007,-0.0469", 0), ("-0.0007,-0.0420", 0), ("-1.6724,-0.7615", 1)]
)
def test_verify_printed_gains(gain: str, status: int) -> None:
    res = run_cli(
        "design",
        "--verify-gain",
        gain,
        "--alpha",
        "0.04",
        "--eta",
        "0.04",
        "--mu1",
        "4",
        "--mu2",
        "0.3",
        "--json",
    )
    assert res.returncode == status, res.stderr
    assert json.loads(res.stdout)["certificate"]["certified"] is (status == 0)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (
            [
                "--method",
                "input-bound",
                "--alpha",
                "0.04",
                "--eta",
                "0.001",
                "--mu1",
                "4",
                "--mu2",
                "0.3",
            ],
            "eta",
        ),
        (["--method", "input-bound", "--alpha", "0.04"], "design: eta: required field missing"),
        (["--method", "decay", "--alpha", "0.04", "--eta", "1"], "design: eta: not a key"),
        (["--verify-gain", "1,2,3", "--alpha", "0.04"], "--verify-gain"),
        (["--method", "decay", "--alpha", "-1"], "alpha"),
        ([], "--method"),
    ],
)
def test_design_errors_are_one_line(args: list[str], needle: str) -> None:
    res = run_cli("design", *args)
    # Infeasible parameters are a design result (3); every other case is bad input (2).
    assert res.returncode == (3 if "0.001" in args else 2)
    assert needle in _one_line_error(res.stderr)


def test_unstable_gain_verification_prints_and_fails() -> None:
    res = run_cli("design", "--verify-gain", "1,1", "--alpha", "0.04")
    assert res.returncode == 1
    assert "Traceback" not in res.stderr
    assert "certificate" in res.stdout
