"""Faults on the real runtime: separate processes on a real Zenoh bus, recorded to MCAP.

The lockstep runs are bit-identical to the in-process reference with the same faults, so
the reference's measured effects (``tests/test_faults.py``) are the runtime's too.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from helpers import BusProbe, Child, platoon_argv, reserve_endpoint, run_cli, short_scenario
from test_distributed import _strip_timing, endpoint_when_up
from test_faults import ALL_LINK_FAULTS, _binomial_ok

from platoon.protocol.scenario import load_scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, Trajectory
from platoon.tools.bus.config import client_config
from platoon.tools.bus.live_faults import FaultRequestError, list_faults, request_fault
from platoon.tools.inprocess import run_in_process
from platoon.tools.log.reader import open_log
from platoon.tools.log.session import load_run
from platoon.tools.runner import summarise_in_process


def _scenario(tmp_path: Path, tables: str, duration: float) -> Path:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", duration)
    path.write_text(path.read_text() + tables)
    return path


def test_every_link_fault_in_lockstep_is_bit_identical_and_recorded(tmp_path: Path) -> None:
    path = _scenario(tmp_path, ALL_LINK_FAULTS, 3.0)
    out = tmp_path / "out"
    res = run_cli("run", "--allow-not-verified", str(path), "--out", str(out), "--no-plots", "-q")
    assert res.returncode == 0, res.stderr
    ref = run_in_process(load_scenario(path))
    got = Trajectory.load(out / "trajectory.npz")
    assert got.equal(ref.trajectory)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["faults"]["links"] == ref.faults
    ref_summary = summarise_in_process(ref).to_dict()
    assert _strip_timing(summary["robots"]) == _strip_timing(ref_summary["robots"])
    assert summary["checks"] == ref_summary["checks"]
    world = json.loads((out / "world.json").read_text())
    # The agent of f1 discarded the duplicates; the leader's rejected the NaN payloads.
    assert world["bus"]["rejected"] == {}
    # Every applied fault is a message on the bus, and so in the log.
    rec = load_run(open_log(out / "session.mcap"))
    logged = Counter((f.link, f.action) for f in rec.faults)
    expected = Counter({(link, a): n for link, c in ref.faults.items() for a, n in c.items()})
    for key in ("sent", "delivered"):
        for link in ref.faults:
            expected.pop((link, key), None)
    assert logged == expected
    # The log rebuilds the trajectory, fallbacks and message ages included.
    assert rec.trajectory().equal(got)


def test_kill_restart_and_freeze_in_lockstep_match_the_reference(tmp_path: Path) -> None:
    tables = (
        '\n[[fault]]\nrobot = "f1"\nkind = "kill"\nstart = 0.5\nrestart_after = 1.0\n'
        '[[fault]]\nrobot = "f2"\nkind = "freeze"\nstart = 2.0\nend = 2.3\n'
        '[[fault]]\nrobot = "leader"\nkind = "kill"\nstart = 2.5\n'
    )
    path = _scenario(tmp_path, tables, 3.0)
    out = tmp_path / "out"
    res = run_cli("run", "--allow-not-verified", str(path), "--out", str(out), "--no-plots", "-q")
    assert res.returncode == 0, res.stderr
    got = Trajectory.load(out / "trajectory.npz")
    # A frozen agent answers late after its thaw, what the reference models as no answer.
    assert got.equal(run_in_process(load_scenario(path)).trajectory, records=False)
    assert (got.fallback[100:150, 1] == FALLBACK_BRAKE).all()
    world = json.loads((out / "world.json").read_text())
    requested = [
        (e["k"], e["robot"], e["detail"]) for e in world["events"] if e["kind"] == "process_fault"
    ]
    assert requested == [
        (50, "f1", "kill requested"),
        (150, "f1", "restart requested"),
        (200, "f2", "freeze requested"),
        (230, "f2", "thaw requested"),
        (250, "leader", "kill requested"),
    ]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_codes"]["agent-leader"] == -9
    assert summary["exit_codes"]["agent-f1"] == 0  # the restarted one
    assert (out / "logs" / "agent-f1.restart1.log").is_file()


def test_live_fault_applied_and_cleared_on_a_running_world(tmp_path: Path) -> None:
    # Realtime, with a scheduled delay on f2's measurements too: the channel works on the
    # wall clock in ticks, as in lockstep.
    delay = '\n[[fault]]\nlink = "meas"\nrobot = "f2"\nkind = "delay"\ndelay = 0.05\n'
    path = _scenario(tmp_path, delay, 10.0)
    endpoint = reserve_endpoint()
    out = tmp_path / "world"
    world = Child(
        platoon_argv(
            "world",
            str(path),
            "--listen",
            endpoint,
            "--run",
            "live",
            "--out",
            str(out),
            "--clock",
            "realtime",
        )
    )
    agents: list[Child] = []
    try:
        world.wait_line(": ready", 60)
        agents = [
            Child(platoon_argv("agent", "--robot", r, "--connect", endpoint, str(path)))
            for r in ("leader", "f1", "f2")
        ]
        world.wait_line(": running", 120)
        common = ("fault", "--run", "live", "--connect", endpoint)
        # The bad request first: its process must not compete with the agents for the CPU
        # while the good one's window is open (a starved agent sends fewer replies than
        # ticks). The clear goes through the same client code from this process, which is
        # faster than starting another `platoon`.
        bad = run_cli(*common, "--robot", "f9", "--link", "cmd", "--kind", "drop", "--p", "0.5")
        assert bad.returncode == 2 and "names no robot" in bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1
        good = run_cli(*common, "--robot", "f1", "--link", "cmd", "--kind", "drop", "--p", "1")
        assert good.returncode == 0, good.stderr
        assert "drop on cmd/f1 from tick" in good.stdout
        applied = int(good.stdout.rsplit("tick", 1)[1])
        # Only f1's command link: a clear of everything would end f2's scheduled delay too.
        detail = request_fault(client_config([endpoint]), "live", "clear", None, "f1", "cmd")
        cleared = int(detail.rsplit("tick", 1)[1])
        assert world.wait(60) == 0, world.err
        for a in agents:
            assert a.wait(30) == 0, a.err
    finally:
        for c in (world, *agents):
            c.kill()
    report = json.loads((out / "world.json").read_text())
    kinds = [e["kind"] for e in report["events"]]
    assert kinds.count("live_fault") == 2 and kinds.count("live_fault_rejected") == 1
    # With p = 1 every command of f1 sent between the two requests was lost, no other.
    c = report["faults"]["cmd/f1"]
    assert c["window_start"] == c["window_end"] == 1
    # (An agent that falls behind answers only its newest measurement, so a loaded machine
    # sends a few fewer replies than ticks.)
    assert 0.8 * (cleared - applied) <= c["dropped"] <= cleared - applied + 2
    traj = Trajectory.load(out / "trajectory.npz")
    assert traj.fallback[applied + 2 : cleared - 1, 1].all()
    # After the clear only a late reply on a loaded machine makes the world hold.
    assert (traj.fallback[cleared + 2 :, 1] != 0).mean() < 0.2
    # Other links show only what a loaded machine does in realtime (two replies in a tick).
    acting = {n for n, c in report["faults"].items() if set(c) & {"dropped", "delayed"}}
    assert acting == {"cmd/f1", "meas/f2"}
    m = report["faults"]["meas/f2"]
    assert m["delayed"] == m["sent"] == report["realtime"]["ticks"]
    # The 50 ms delay makes every command of f2 answer a measurement at least 5 ticks old,
    # and exactly 5 whenever the agent keeps up. How often it keeps up is a matter of the
    # machine's load in realtime (two test workers on 2 cores starve it at times: 0.898 of
    # the ticks at age 5 was seen), so that share is not asserted; braking ticks have age -1.
    ages = traj.age[10:, 2]
    assert ages[ages >= 0].min() == 5


def test_a_sweep_tabulates_and_plots_a_short_grid(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 4.0)
    out = tmp_path / "sweep"
    res = run_cli(
        "sweep",
        str(path),
        "--link",
        "cmd",
        "--kind",
        "drop",
        "--values",
        "0,0.5",
        "--seeds",
        "2",
        "--jobs",
        "1",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    data = json.loads((out / "sweep.json").read_text())
    assert [r["value"] for r in data["rows"]] == [0.0, 0.5]
    assert len(data["runs"]) == 4 and (out / "sweep.png").stat().st_size > 0
    runs = {(r["value"], r["seed"]): r for r in data["runs"]}
    for seed in data["seeds"]:
        assert runs[(0.0, seed)]["held_ticks"] == 0 < runs[(0.5, seed)]["held_ticks"]
    assert "steady |e_p|" in res.stdout
    bad = run_cli("sweep", str(path), "--link", "cmd", "--kind", "drop", "--values", "0,1.5")
    assert bad.returncode == 2 and "must be <= 1" in bad.stderr


@pytest.mark.parametrize("args", [("--values", "x"), ("--values", "0", "--set", "nokey")])
def test_sweep_rejects_bad_flags_in_one_line(tmp_path: Path, args: tuple[str, ...]) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 1.0)
    res = run_cli("sweep", str(path), "--link", "cmd", "--kind", "drop", *args)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_loss_policy_flags_act_the_same_in_both_modes(tmp_path: Path) -> None:
    tables = '\n[[fault]]\nlink = "cmd"\nrobot = "f1"\nkind = "drop"\np = 0.6\n'
    path = _scenario(tmp_path, tables, 2.0)
    outs = {}
    for mode in ("in-process", "distributed"):
        outs[mode] = tmp_path / mode
        extra = ("--in-process",) if mode == "in-process" else ("--no-record",)
        args = ("run", str(path), "--out", str(outs[mode]), "--no-plots", "-q", "--hold", "0.02")
        args += ("--allow-not-verified",)
        res = run_cli(*args, *extra)
        assert res.returncode == 0, res.stderr
    a = Trajectory.load(outs["in-process"] / "trajectory.npz")
    b = Trajectory.load(outs["distributed"] / "trajectory.npz")
    assert a.equal(b)
    assert (a.fallback[:, 1] == FALLBACK_BRAKE).any()  # 3 ticks of hold, then brakes
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(path),
        "--in-process",
        "--policy",
        "abort",
        "-q",
        "--no-plots",
        "--out",
        str(tmp_path / "abort"),
    )
    assert res.returncode == 4
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "the policy is abort" in lines[0], res.stderr


def _tick(detail: str) -> int:
    """The tick at the end of ``... from tick <k>`` or in ``... at tick <k> (...)``."""
    return int(detail.rsplit("tick ", 1)[1].split()[0])


def test_named_live_faults_are_listed_removed_by_name_and_recorded(tmp_path: Path) -> None:
    # One realtime run, recorded: two named drops, a list, a removal, a list again.
    path = _scenario(tmp_path, "", 6.0)
    endpoint = reserve_endpoint()
    run = "named"
    out = tmp_path / "out"
    argv = ("run", "--allow-not-verified", str(path), "--out", str(out), "--no-plots", "-q")
    launcher = Child(platoon_argv(*argv, "--clock", "realtime", "--listen", endpoint, "--run", run))
    common = ("fault", "--run", run, "--connect", endpoint)
    try:
        with BusProbe(endpoint_when_up(launcher, endpoint), run) as probe:
            probe.wait_event("start", timeout=120)
            a = run_cli(*common, "--robot", "f1", "--link", "cmd", "--loss", "50%", "--name",
                        "lossy", "--json")  # fmt: skip
            assert a.returncode == 0, a.stderr
            added_a = json.loads(a.stdout)
            # The rest in this process, in milliseconds each: the run (6 s of realtime)
            # must still have most of its ticks ahead after the removal.
            conf = client_config([endpoint])
            spec_b = {"robot": "f2", "link": "meas", "kind": "loss", "p": 0.5, "start": 0.0}
            detail_b = request_fault(conf, run, "add", spec_b, None, None)
            k_first, first_faults = list_faults(conf, run)
            detail_r = request_fault(conf, run, "remove", None, None, None, name="lossy")
            k_after, after = list_faults(conf, run)
            with pytest.raises(FaultRequestError) as refused:
                request_fault(conf, run, "remove", None, None, None, name="lossy")
        status = launcher.wait(120)
    finally:
        launcher.kill()
    assert status == 0, launcher.err[-5:]
    # The replies: the given name, a generated one, then exactly those two listed.
    assert added_a["name"] == "lossy" and added_a["op"] == "add"
    assert detail_b.startswith("drop-meas-f2-1: ")  # the run's second live fault
    t_a, t_b = _tick(added_a["detail"]), _tick(detail_b)
    assert k_first >= t_b
    assert [(f["name"], f["links"], f["state"]) for f in first_faults] == [
        ("lossy", ["cmd/f1"], "active"),
        ("drop-meas-f2-1", ["meas/f2"], "active"),
    ]
    assert [(f["params"], f["start_tick"], f["end_tick"]) for f in first_faults] == [
        ({"p": 0.5}, t_a, None),
        ({"p": 0.5}, t_b, None),
    ]
    t_r = _tick(detail_r)
    assert detail_r.startswith("removed lossy: drop on cmd/f1")
    assert k_after >= t_r and [f["name"] for f in after] == ["drop-meas-f2-1"]
    assert str(refused.value) == "fault: name: no fault named 'lossy' in this run"
    # The log shows exactly that: the requests as events (a list is not one) ...
    rec = load_run(open_log(out / "session.mcap"))
    live = [(e.kind, e.k, e.detail) for e in rec.events if e.kind.startswith("live_fault")]
    assert live == [
        ("live_fault", t_a, added_a["detail"]),
        ("live_fault", t_b, detail_b),
        ("live_fault", t_r, detail_r),
        ("live_fault_rejected", live[3][1], "fault: name: no fault named 'lossy' in this run"),
    ]
    # ... and on `faults`: lossy's window from t_a to t_r, its drops only inside it.
    windows = [
        (f.link, f.action, f.k) for f in rec.faults if f.action in ("window_start", "window_end")
    ]
    assert windows == [
        ("cmd/f1", "window_start", t_a),
        ("meas/f2", "window_start", t_b),
        ("cmd/f1", "window_end", t_r),
    ]
    drops = {
        link: [f.k for f in rec.faults if f.link == link and f.action == "dropped"]
        for link in ("cmd/f1", "meas/f2")
    }
    assert drops["cmd/f1"] and t_a <= min(drops["cmd/f1"]) and max(drops["cmd/f1"]) < t_r
    # The removed fault stopped acting while the other went on dropping half of f2's.
    kept_after = [k for k in drops["meas/f2"] if k >= t_r]
    ticks_after = rec.trajectory().ticks - t_r
    assert ticks_after >= 100 and _binomial_ok(len(kept_after), ticks_after, 0.5)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--loss", "120%"), "fault: --loss: must be <= 100%, got '120%'"),
        (("--delay", "30 parsecs"), "fault: --delay: '30 parsecs' is not a duration"),
        (("--loss", "2%", "--after", "-5ms"), "fault: --after: must be >= 0, got '-5ms'"),
        (("--kind", "drop", "--p", "2"), "fault: --p: must be <= 1, got '2' (a fraction;"),
        (("--delay", "30ms", "--jitter", "1 fortnight"), "fault: --jitter: '1 fortnight'"),
        (("--loss", "2%", "--rate", "1mbit"), "fault: --rate: netem's rate is not supported"),
        (("--loss", "2%", "--duplicate", "1%"), "are two faults: one per request"),
    ],
)
def test_bad_fault_options_name_the_option_and_value(args: tuple[str, ...], message: str) -> None:
    # Refused before connecting: no world listens at the endpoint.
    common = ("fault", "--run", "x", "--connect", "tcp/127.0.0.1:9", "--robot", "f1")
    res = run_cli(*common, "--link", "cmd", *args)
    assert res.returncode == 2 and res.stdout == ""
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("platoon: error: ") and message in line, line
