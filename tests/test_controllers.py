"""The controller interface: a user's class, named by the scenario, runs like ours.

docs/controllers.md. The example controller is docs/examples/pd_controller.py, run by
docs/examples/pd-case2.toml; the built-in is platoon.agents.builtin:Paper.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import psutil
import pytest
from helpers import ROOT, SCENARIOS, platoon_argv, run_cli, short_scenario

from platoon.agents.build import build_controller
from platoon.agents.controller import ControllerError, load_controller
from platoon.protocol.errors import ScenarioError
from platoon.protocol.scenario import load_scenario, parse_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.inprocess import run_in_process

EXAMPLE = ROOT / "docs" / "examples" / "pd-case2.toml"
CASE2 = SCENARIOS / "paper-5.2-formation-case2-printed.toml"


def test_naming_the_built_in_is_bit_identical_to_the_default(tmp_path: Path) -> None:
    text = CASE2.read_text().replace(
        'id = "f1"\n', 'id = "f1"\ncontroller = "platoon.agents.builtin:Paper"\n'
    )
    named = parse_scenario(text, "named.toml")
    assert named.robot("f1").controller == "platoon.agents.builtin:Paper"
    a = run_in_process(named).trajectory
    b = run_in_process(load_scenario(CASE2)).trajectory
    assert a.equal(b)
    ex = load_scenario(EXAMPLE)  # a scenario with [robot.params] hashes and compares
    as_int = parse_scenario(EXAMPLE.read_text().replace("kp = 1.0", "kp = 1"), str(EXAMPLE))
    assert ex == as_int and hash(ex) == hash(as_int)  # 1 == 1.0: equal, so equal hashes


def test_a_users_controller_runs_in_process_and_distributed_alike(tmp_path: Path) -> None:
    runs = {}
    for mode, extra in (("in", ("--in-process",)), ("dist", ())):
        out = tmp_path / mode
        res = run_cli("run", str(EXAMPLE), *extra, "-o", str(out), "-q", "--no-plots")
        # It claims no guarantee: NOT VERIFIED (exit 8), never PASSED.
        assert res.returncode == 8, res.stdout + res.stderr
        assert "  not verified: f1: its design (pd) claims no guarantee" in res.stdout
        runs[mode] = out
    a = Trajectory.load(runs["in"] / "trajectory.npz")
    b = Trajectory.load(runs["dist"] / "trajectory.npz")
    assert a.equal(b), "the user's controller is not bit-identical across modes"
    summary = json.loads((runs["dist"] / "summary.json").read_text())
    assert summary["robots"]["f1"]["design"]["method"] == "pd"
    assert summary["robots"]["f2"]["steady_state_position_error"] < 0.01  # it does control
    checked = run_cli("check", str(runs["dist"] / "session.mcap"), "--json")
    assert checked.returncode == 8
    assert json.loads(checked.stdout)["checks"] == summary["checks"]


@pytest.mark.parametrize(
    ("controller", "params", "expected"),
    [
        (
            "nosuchpkg.mod:PD",
            "",
            "robot f1: controller 'nosuchpkg.mod:PD': no module named 'nosuchpkg'",
        ),
        ("pd_controller.py:Nope", "", "'pd_controller.py' has no 'Nope'"),
        ("missing.py:PD", "", "no such file"),
        (
            "platoon.agents.lmi:GainResult",
            "",
            "is not a subclass of platoon.agents.controller.ControllerBase",
        ),
        ("pd_controller.py:PD", "kp = 1.0\n", "params.kv: Field required"),
        (
            "pd_controller.py:PD",
            "kp = -1.0\nkv = 1.0\n",
            "params.kp: Input should be greater than 0",
        ),
        (
            "pd_controller.py:PD",
            "kp = 1.0\nkv = 1.0\nkd = 2\n",
            "params.kd: Extra inputs are not permitted",
        ),
    ],
)
def test_bad_controller_references_are_one_line_and_exit_2(
    tmp_path: Path, controller: str, params: str, expected: str
) -> None:
    text = EXAMPLE.read_text()
    first = text.index('controller = "pd_controller.py:PD"')
    head, tail = text[:first], text[first:]
    tail = tail.replace('controller = "pd_controller.py:PD"', f'controller = "{controller}"', 1)
    tail = tail.replace("kp = 1.0\nkv = 1.5\n", params, 1)
    path = tmp_path / "bad.toml"
    (tmp_path / "pd_controller.py").write_text((EXAMPLE.parent / "pd_controller.py").read_text())
    path.write_text(head + tail)
    for extra in (("--in-process",), ()):
        res = run_cli("run", str(path), *extra, "-o", str(tmp_path / "o"), "-q", "--no-plots")
        assert res.returncode == 2, res.stdout + res.stderr
        (line,) = res.stderr.strip().splitlines()
        assert expected in line, line
        if not extra:  # distributed: nothing was started
            assert not (tmp_path / "o" / "logs").exists()


@pytest.mark.parametrize(
    ("where", "status", "expected"),
    [
        ("init", 2, "__init__ raised RuntimeError('boom in init')"),
        ("design", 2, "design() raised RuntimeError('boom in design')"),
        ("step", 4, "its controller's step() raised RuntimeError('boom in step') at tick 0"),
    ],
)
def test_a_controller_that_raises_is_one_line(
    tmp_path: Path, where: str, status: int, expected: str
) -> None:
    (tmp_path / "boom.py").write_text(
        "from platoon.agents.controller import ControllerBase, uncertified\n"
        "class Boom(ControllerBase):\n"
        "    def __init__(self, context, params):\n"
        "        super().__init__(context, params)\n"
        f"        if {where == 'init'}: raise RuntimeError('boom in init')\n"
        "    def design(self):\n"
        f"        if {where == 'design'}: raise RuntimeError('boom in design')\n"
        "        return uncertified('boom')\n"
        "    def step(self, meas):\n"
        "        raise RuntimeError('boom in step')\n"
    )
    (tmp_path / "pd_controller.py").write_text((EXAMPLE.parent / "pd_controller.py").read_text())
    path = tmp_path / "boom.toml"
    text = EXAMPLE.read_text().replace(
        'controller = "pd_controller.py:PD"', 'controller = "boom.py:Boom"', 1
    )
    path.write_text(text.replace("kp = 1.0\nkv = 1.5\n", "", 1))
    res = run_cli("run", str(path), "--in-process", "-o", str(tmp_path / "o"), "-q", "--no-plots")
    assert res.returncode == status, res.stdout + res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert expected in line and "robot f1" in line, line


def test_a_malformed_reference_is_a_scenario_error() -> None:
    text = CASE2.read_text().replace('id = "f1"\n', 'id = "f1"\ncontroller = "no colon"\n')
    with pytest.raises(ScenarioError, match="controller"):
        parse_scenario(text, "bad.toml")
    text = CASE2.read_text().replace('id = "f1"\n', 'id = "f1"\nparams = { kp = 1 }\n')
    with pytest.raises(ScenarioError, match="params: only for a 'controller'"):
        parse_scenario(text, "bad.toml")


def test_the_agent_override_and_its_early_error(tmp_path: Path) -> None:
    pd = str(EXAMPLE.parent / "pd_controller.py") + ":PD"
    scn = load_scenario(EXAMPLE)
    c = build_controller(scn, "f1", pd)  # the same class, named on the command line
    assert c.design.method == "pd" and not c.design.certificate.certified
    # Case 2's f1 has no [robot.params]: the override's schema rejects that.
    with pytest.raises(ControllerError, match=r"robot f1: controller .*params\.kp: Field required"):
        build_controller(load_scenario(CASE2), "f1", pd)
    # platoon agent --controller fails before it waits for any world.
    res = run_cli("agent", "--robot", "f1", "--controller", "nosuchpkg:X", str(CASE2))
    assert res.returncode == 2
    (line,) = res.stderr.strip().splitlines()
    assert "no module named 'nosuchpkg'" in line
    assert load_controller("platoon.agents.builtin:Paper").__name__ == "Paper"


def test_agent_command_runs_a_foreign_process_as_one_of_ours(tmp_path: Path) -> None:
    # A wrapper that leaves its mark, then our own agent: same start-up wait, logs, exit
    # status and verdict as the agent the launcher would have started itself.
    out = tmp_path / "o"
    exe = platoon_argv()[0]
    agent = f"exec {exe} agent --robot {{robot}} --run {{run}} --connect {{connect}} {{scenario}}"
    cmd = f"f1=sh -c 'echo FOREIGN-MARK; {agent}'"
    # 30 s of the 60: still long enough for the verdict to be PASSED.
    case2 = short_scenario(tmp_path, CASE2.stem, 30.0)
    res = run_cli("run", str(case2), "--agent-command", cmd, "-o", str(out), "-q", "--no-plots")
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "PASSED" and summary["exit_codes"]["agent-f1"] == 0
    log = (out / "logs" / "agent-f1.log").read_text()
    assert log.startswith("FOREIGN-MARK\n") and "platoon-agent f1: ready" in log
    ref = run_in_process(load_scenario(case2)).trajectory
    assert Trajectory.load(out / "trajectory.npz").equal(ref)


def test_an_agent_written_from_the_protocol_alone_is_bit_identical(tmp_path: Path) -> None:
    # docs/examples/minimal_agent.py imports zenoh and msgpack only, and runs the same PD
    # arithmetic as docs/examples/pd_controller.py: the lockstep run must not change.
    agent = ROOT / "docs" / "examples" / "minimal_agent.py"
    assert "platoon" not in {
        line.split()[1].split(".")[0]
        for line in agent.read_text().splitlines()
        if line.startswith(("import ", "from "))
    }
    out = tmp_path / "o"
    cmd = f"f1={sys.executable} {agent} {{robot}} {{run}} {{connect}} {{scenario}}"
    res = run_cli("run", str(EXAMPLE), "--agent-command", cmd, "-o", str(out), "-q", "--no-plots")
    assert res.returncode == 8, res.stdout + res.stderr  # claims nothing: NOT VERIFIED
    assert "  not verified: f1: its design (pd-minimal) claims no guarantee" in res.stdout
    assert "minimal-agent f1: done: 6000 commands" in (out / "logs" / "agent-f1.log").read_text()
    ref = run_in_process(load_scenario(EXAMPLE)).trajectory
    assert Trajectory.load(out / "trajectory.npz").equal(ref)


def test_agent_command_that_never_publishes_gains_times_out_and_is_stopped(
    tmp_path: Path,
) -> None:
    res = run_cli(
        "run",
        str(CASE2),
        "--agent-command",
        "f2=sh -c 'sleep 617; true'",  # a wrapper whose child outlives a signal to it
        "--startup-timeout",
        "3",
        "-o",
        str(tmp_path / "o"),
        "-q",
        "--no-plots",
    )
    assert res.returncode == 5, res.stdout + res.stderr
    assert "no agent for f2" in res.stderr.strip().splitlines()[-1]
    left = [p.info["cmdline"] for p in psutil.process_iter(["cmdline"])]
    assert ["sleep", "617"] not in left, "the foreign agent's process group was not stopped"


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("--agent-command", "ghost=sleep 1"), "no robot 'ghost' in the scenario"),
        (("--agent-command", "f1"), "'f1' is not ROBOT=COMMAND"),
        (("--agent-command", "f1=sleep 'x"), "No closing quotation"),
        (("--agent-command", "f1=sleep 1", "--agent-command", "f1=sleep 2"), "given twice"),
        (("--agent-command", "f1=sleep 1", "--in-process"), "--in-process starts none"),
        (("--agent-command", "f1=no-such-program-x"), "no program 'no-such-program-x'"),
        (("--agent-command", "f1=sleep 1", "--secure", "/nonexistent"), "not with --secure"),
    ],
)
def test_bad_agent_commands_are_one_line_and_exit_2(
    tmp_path: Path, args: tuple[str, ...], expected: str
) -> None:
    res = run_cli("run", str(CASE2), *args, "-o", str(tmp_path / "o"), "-q", "--no-plots")
    assert res.returncode == 2, res.stdout + res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert expected in line, line
    assert not (tmp_path / "o" / "logs").exists()
