"""The string-stable law: the predecessor's command fed forward (theory-notes §14).

platoon.agents.builtin:StringStable; its chains come from docs/examples/chain.py and
docs/string-stability.md reports them. The distributed test runs real agents that read
their predecessor's ``cmd`` key, and must be bit-identical to the in-process reference.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from helpers import ROOT, SCENARIOS, run_cli

from platoon.agents.builtin import StringStable
from platoon.protocol.messages import Command
from platoon.protocol.scenario import load_scenario, parse_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.inprocess import run_in_process
from platoon.tools.verdict.summary import evaluate_run

sys.path.insert(0, str(ROOT / "docs" / "examples"))
from chain import chain_toml


def _scenario(tmp_path: Path, n: int, law: str, duration: float, extra: str = "") -> Path:
    path = tmp_path / f"chain-{n}-{law}.toml"
    path.write_text(chain_toml(n, law, duration=duration) + extra)
    return path


def _peaks(traj: Trajectory) -> np.ndarray:
    """Peak true position error of each robot, in scenario order."""
    return np.nanmax(np.hypot(traj.error[:, :, 0], traj.error[:, :, 1]), axis=0)


def test_errors_do_not_grow_along_the_chain_and_the_paper_law_s_do(tmp_path: Path) -> None:
    """Property: with the feed-forward every link sees only its own noise."""
    peaks = {}
    for law in ("paper", "string-stable"):
        peaks[law] = _peaks(
            run_in_process(load_scenario(_scenario(tmp_path, 6, law, 30.0))).trajectory
        )
    paper, ss = peaks["paper"][1:], peaks["string-stable"][1:]  # the followers
    assert paper[-1] / paper[0] > 2.0, paper  # the paper's chain amplifies (Seiler et al.)
    # Every follower of the string-stable chain stays at its noise floor: a few mm, the
    # same for every link to within the noise's own spread.
    assert np.all(ss < 5e-3), ss
    assert ss.max() / ss.min() < 1.25, ss


def test_the_string_stable_chain_passes_its_checks(tmp_path: Path) -> None:
    result = run_in_process(load_scenario(_scenario(tmp_path, 4, "string-stable", 30.0)))
    scenario, traj = result.scenario, result.trajectory
    from platoon.tools.verdict.checks import DesignInfo

    designs = {
        rid: DesignInfo(
            method=c.design.method,
            K=np.asarray(c.design.K),
            P=np.asarray(c.design.P),
            certificate=c.design.certificate.to_dict(),
            law=c.law.declared_law,
        )
        for rid, c in result.controllers.items()
    }
    assert designs["f1"].certificate["disturbance"] == "unannounced"
    assert designs["leader"].certificate["disturbance"] == "acceleration"
    _, verdict, evals, _ = evaluate_run(scenario, traj, designs)
    assert verdict.status == "PASSED", verdict
    # Assumption 2 on the unannounced acceleration holds after the leader's start-up
    # (where it saturates and its command is not what it does), so most of the run is
    # checked; on the predecessor's raw acceleration (the paper's form) it would not be.
    for rid in ("f1", "f2", "f3"):
        hyp = evals[rid].hypotheses
        assert hyp.coverage > 0.9, (rid, hyp.failed)
    from platoon.tools.verdict.hypotheses import evaluate

    raw = evaluate(scenario, traj, "f2", "acceleration")
    assert raw.failed["assumption2"] > 0.5 * traj.ticks


class _DoubleFeed(StringStable):
    """A broken string-stable law: it feeds the predecessor's command forward twice."""

    def predecessor_command(self, cmd: Command) -> None:
        self.law.lead = (2.0 * cmd.u[0], 2.0 * cmd.u[1])  # type: ignore[union-attr]


def test_the_string_stable_law_on_the_papers_circle_keeps_its_input_bound() -> None:
    # The issue's false FAIL: on §5.1's circle the check subtracted only the reference's
    # feed-forward, not the predecessor's command the law adds (0.094 against 0.045).
    from platoon.tools.runner import summarise_in_process

    text = (SCENARIOS / "paper-5.1-formation-case1-printed.toml").read_text()
    law = 'controller = "platoon.agents.builtin:StringStable"\n'
    assert text.count('id = "f1"\n') == 1
    scn = parse_scenario(text.replace('id = "f1"\n', 'id = "f1"\n' + law), "ss-5.1.toml")
    summary = summarise_in_process(run_in_process(scn))
    assert summary.robots["f1"].law == "string-stable"
    bound = summary.check("input_bound", "f1")
    assert bound is not None and bound.status == "passed", bound
    assert bound.value is not None and bound.limit is not None and bound.value <= bound.limit
    assert summary.verdict == "PASSED", summary.failed_checks + summary.not_verified


def test_a_wrong_feed_forward_is_never_passed(tmp_path: Path) -> None:
    """The verdict computes what the law would have sent, not what the follower claims."""
    path = _scenario(tmp_path, 3, "string-stable", 30.0)
    scenario = load_scenario(path)
    from platoon.agents.build import Controller
    from platoon.agents.controller import RobotContext

    controllers = {}
    for r in scenario.robots:
        law = (_DoubleFeed if not r.is_leader else StringStable)(
            RobotContext(scenario, r), StringStable.Params()
        )
        design = law.design()
        controllers[r.id] = Controller(
            r.id,
            law,
            design,
            law.step,
            None if r.is_leader else law.predecessor_command,
            r.follows,
        )
    result = run_in_process(scenario, controllers=controllers)
    from platoon.tools.verdict.checks import DesignInfo

    designs = {
        rid: DesignInfo(
            c.design.method,
            np.asarray(c.design.K),
            np.asarray(c.design.P),
            c.design.certificate.to_dict(),
            c.law.declared_law,
        )
        for rid, c in controllers.items()
    }
    _, verdict, _, _ = evaluate_run(scenario, result.trajectory, designs)
    # The law is computed again: the doubled feed-forward is FAILED at its first command.
    assert verdict.status == "FAILED", verdict
    assert "conformance:f1" in verdict.failed


def test_distributed_agents_feed_forward_bit_identically(tmp_path: Path) -> None:
    """Real agents read their predecessor's cmd key, bit-identically to the reference,
    under command delay and loss, a blackout of f2's measurements (f3 must not wait for a
    command f2 will not send), a follower killed and restarted (its successor must not wait
    for the dead one; the restarted one starts with no predecessor command, as the
    reference's remade one does), a frozen follower and a killed leader."""
    faults = (
        '\n[[fault]]\nkind = "delay"\nrobot = "*"\nlink = "cmd"\ndelay = 0.05\n'
        '\n[[fault]]\nkind = "drop"\nrobot = "*"\nlink = "cmd"\np = 0.2\n'
        '\n[[fault]]\nkind = "blackout"\nrobot = "f2"\nlink = "meas"\nstart = 1.0\nend = 1.03\n'
        '\n[[fault]]\nrobot = "f1"\nkind = "kill"\nstart = 0.5\nrestart_after = 1.0\n'
        '\n[[fault]]\nrobot = "f2"\nkind = "freeze"\nstart = 2.0\nend = 2.3\n'
        '\n[[fault]]\nrobot = "leader"\nkind = "kill"\nstart = 2.5\n'
    )
    path = _scenario(tmp_path, 4, "string-stable", 3.0, faults)
    runs = {}
    for mode, extra in (("in", ("--in-process",)), ("dist", ())):
        out = tmp_path / mode
        # With the leader killed and braking, the robots come within 0.11 m of each other:
        # the requirement of no collision fails, as it should (allowed here).
        res = run_cli(
            "run", str(path), *extra, "-o", str(out), "-q", "--no-plots", "--allow-failed-checks"
        )
        assert res.returncode == 0, res.stdout + res.stderr
        runs[mode] = out
    a = Trajectory.load(runs["in"] / "trajectory.npz")
    b = Trajectory.load(runs["dist"] / "trajectory.npz")
    # A frozen agent answers late after its thaw, what the reference models as no answer.
    assert a.equal(b, records=False), "the string-stable chain is not bit-identical across modes"
    summary = json.loads((runs["dist"] / "summary.json").read_text())
    assert summary["robots"]["f1"]["design"]["certificate"]["disturbance"] == "unannounced"
    # No follower waited in vain for a predecessor command (a warning in its log).
    logs = sorted((runs["dist"] / "logs").glob("agent-*.log"))
    assert len(logs) >= 5  # four agents and f1's restart
    assert not [p.name for p in logs if "no command of" in p.read_text()]
    # The log alone gives the same checks: the certificate travels in the gains message.
    checked = run_cli("check", str(runs["dist"] / "session.mcap"), "--json")
    assert json.loads(checked.stdout)["checks"] == summary["checks"], checked.stderr


def test_the_shipped_chains_are_the_generator_s() -> None:
    """scenarios/chain-32-*.toml are docs/examples/chain.py's output, as their header says."""
    for law in ("paper", "string-stable"):
        shipped = (SCENARIOS / f"chain-32-{law}.toml").read_text()
        assert shipped == chain_toml(32, law)
        parse_scenario(shipped, f"chain-32-{law}.toml")
