"""The channel model, the loss policy and the fault schema, tested by their properties.

Each fault kind has its measured effect here: rates within binomial bounds, delays in
exact ticks, Gilbert–Elliott loss against its stationary rate and burst length, windows
at their ticks. The distributed runtime's agreement with these is in
``tests/test_faults_distributed.py``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import SCENARIOS, short_scenario

from platoon.protocol.errors import ScenarioError
from platoon.protocol.faults import tick_of, ticks_of
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import load_scenario, parse_fault, parse_scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, FALLBACK_NONE
from platoon.tools.inprocess import run_in_process
from platoon.world.actuator import Actuator, PolicyAbort
from platoon.world.channel import Channel, FaultEvent
from platoon.world.schedule import process_actions

DT = 0.01
ROBOTS = ("leader", "f1", "f2")


def _meas(k: int, robot: str = "f1") -> Measurement:
    return Measurement(k=k, robot=robot, pos=(0.1, 0.2), vel=(0.3, 0.4), theta=0.5, v=0.6)


def _cmd(k: int, robot: str = "f1") -> Command:
    return Command(k=k, robot=robot, a=0.1, omega=0.2, u=(0.3, 0.4), u_fb=(0.5, 0.6))


def _channel(*faults: dict[str, Any], seed: int = 7) -> tuple[Channel, list[FaultEvent]]:
    events: list[FaultEvent] = []
    specs = [parse_fault(f) for f in faults]
    return Channel.for_faults(ROBOTS, seed, DT, specs, events.append), events


def _pump_meas(ch: Channel, ticks: int, robot: str = "f1") -> dict[int, int]:
    """Send one measurement per tick; return {send tick: tick it was read} for the read."""
    read: dict[int, int] = {}
    for k in range(ticks):
        ch.begin_tick(k)
        ch.send_meas(k, _meas(k, robot))
        got = ch.deliver(k, robot).newest
        if got is not None and ch.validate(k, "meas", robot, got):
            ch.accept("meas", robot, got.msg_k)
            read[got.msg_k] = k
    return read


def _binomial_ok(n: int, trials: int, p: float, z: float = 5.0) -> bool:
    return abs(n - trials * p) <= z * math.sqrt(trials * p * (1 - p))


# --------------------------------------------------------------------------- time


def test_tick_rounding_is_exact_despite_float_round_off() -> None:
    assert 0.07 / 0.01 > 7  # the round-off the helper must absorb
    assert ticks_of(0.07, 0.01) == 7
    assert ticks_of(0.05, 0.01) == 5
    assert ticks_of(0.051, 0.01) == 6
    assert ticks_of(0.0, 0.01) == 0
    assert tick_of(1.0, 0.01) == 100


def test_delay_of_50_ms_at_dt_10_ms_shifts_every_delivery_by_exactly_5_ticks() -> None:
    ch, _ = _channel({"link": "meas", "robot": "f1", "kind": "delay", "delay": 0.05})
    read = _pump_meas(ch, 1000)
    assert len(read) == 1000 - 5
    assert all(k_read - k == 5 for k, k_read in read.items())


def test_delay_jitter_stays_within_its_bounds_and_reorders() -> None:
    spec = {"link": "meas", "robot": "f1", "kind": "delay", "delay": 0.05, "jitter": 0.02}
    ch, events = _channel(spec)
    _pump_meas(ch, 5000)
    delays = [int(ev.detail.split()[0]) for ev in events if ev.action == "delayed"]
    assert min(delays) >= ticks_of(0.03, DT) and max(delays) <= ticks_of(0.07, DT)
    assert len(set(delays)) >= 4  # uniform over [3, 7] ticks
    counts = ch.counts()["meas/f1"]
    # Jitter larger than a tick reorders messages; the receiver discards the overtaken.
    assert counts["stale"] + counts["superseded"] > 0
    assert counts["delivered"] + counts["stale"] + counts["superseded"] <= counts["sent"]


def test_normal_jitter_has_its_mean() -> None:
    spec = {
        "link": "cmd",
        "robot": "f2",
        "kind": "delay",
        "delay": 0.1,
        "jitter": 0.03,
        "distribution": "normal",
    }
    ch, events = _channel(spec)
    for k in range(4000):
        ch.send_cmd(k, _cmd(k, "f2"))
    delays = np.array([int(ev.detail.split()[0]) for ev in events if ev.action == "delayed"])
    # ceil shifts the mean up by about half a tick
    assert abs(delays.mean() - 10.5) < 0.3
    assert 2.0 < delays.std() < 4.0


# --------------------------------------------------------------------------- loss


def test_drop_rate_lies_within_binomial_bounds() -> None:
    ch, events = _channel({"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.3})
    for k in range(10_000):
        ch.send_cmd(k, _cmd(k))
        got = ch.effective(k, "f1").newest
        if got is not None:
            ch.accept("cmd", "f1", got.msg_k)
    dropped = ch.counts()["cmd/f1"]["dropped"]
    assert _binomial_ok(dropped, 10_000, 0.3)
    assert dropped == sum(ev.action == "dropped" for ev in events)
    assert ch.counts()["cmd/f1"]["delivered"] == 10_000 - dropped


def test_gilbert_elliott_loss_matches_its_stationary_rate_and_burst_length() -> None:
    p, r = 0.02, 0.25
    ch, events = _channel({"link": "meas", "robot": "f2", "kind": "burst", "p": p, "r": r})
    n = 100_000
    for k in range(n):
        ch.send_meas(k, _meas(k, "f2"))
    lost = sorted(ev.msg_k for ev in events if ev.action == "dropped")
    # netem's order (transition, then loss by the prior state): loss rate = p / (p + r),
    # and a burst (a stay in the bad state) lasts 1/r messages on average.
    assert abs(len(lost) / n - p / (p + r)) < 0.01
    bursts = np.diff(np.flatnonzero(np.diff([-2, *lost]) != 1))
    assert abs(np.mean(bursts) - 1 / r) < 0.4


def test_blackout_loses_exactly_its_window() -> None:
    spec = {"link": "meas", "robot": "f1", "kind": "blackout", "start": 1.0, "end": 1.5}
    ch, events = _channel(spec)
    read = _pump_meas(ch, 300)
    assert set(range(300)) - set(read) == set(range(100, 150))
    windows = [(ev.action, ev.k) for ev in events if ev.action.startswith("window")]
    assert windows == [("window_start", 100), ("window_end", 150)]


def test_duplicates_are_delivered_once() -> None:
    ch, _ = _channel({"link": "meas", "robot": "f1", "kind": "duplicate", "p": 1.0})
    read = _pump_meas(ch, 500)
    c = ch.counts()["meas/f1"]
    assert len(read) == c["delivered"] == 500
    assert c["duplicated"] == c["stale"] == 500


def test_reordered_messages_are_overtaken_and_never_read() -> None:
    spec = {"link": "meas", "robot": "f1", "kind": "reorder", "p": 0.2, "lag": 0.02}
    ch, events = _channel(spec)
    read = _pump_meas(ch, 5000)
    held = {ev.msg_k for ev in events if ev.action == "reordered"}
    assert _binomial_ok(len(held), 5000, 0.2)
    overtaken = {k for k in held if k + 1 not in held and k + 2 not in held}
    assert overtaken and not overtaken & set(read)
    assert all(k_read == k for k, k_read in read.items() if k not in held)  # on time


def test_nan_corruption_is_caught_by_the_wire_validation() -> None:
    spec = {"link": "meas", "robot": "f1", "kind": "corrupt", "field": "vel.y", "p": 0.5}
    ch, events = _channel(spec)
    read = _pump_meas(ch, 2000)
    c = ch.counts()["meas/f1"]
    assert c["corrupted"] == c["rejected"] == 2000 - len(read)
    assert _binomial_ok(c["corrupted"], 2000, 0.5)
    reasons = {ev.detail for ev in events if ev.action == "rejected"}
    assert all("vel" in r and "finite" in r for r in reasons), reasons


def test_bias_corruption_passes_validation_and_adds_exactly_the_bias() -> None:
    spec = {
        "link": "cmd",
        "robot": "f1",
        "kind": "corrupt",
        "mode": "bias",
        "field": "omega",
        "bias": 0.25,
    }
    ch, _ = _channel(spec)
    ch.send_cmd(3, _cmd(3))
    got = ch.effective(3, "f1").newest
    assert got is not None and ch.validate(3, "cmd", "f1", got)
    assert got.corrupted == "bias"
    assert got.payload.omega == 0.2 + 0.25 and got.payload.a == 0.1  # type: ignore[union-attr]


# --------------------------------------------------------------------------- streams


def _drops(ch: Channel, events: list[FaultEvent], link: str, n: int = 3000) -> list[int]:
    for k in range(n):
        for rid in ROBOTS:
            ch.send_meas(k, _meas(k, rid))
            ch.send_cmd(k, _cmd(k, rid))
    return [ev.msg_k for ev in events if ev.link == link and ev.action == "dropped"]  # type: ignore[misc]


def test_a_fault_on_one_link_does_not_change_the_draws_on_another() -> None:
    a = {"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.3}
    ch1, ev1 = _channel(a)
    ch2, ev2 = _channel(
        a,
        {"link": "meas", "robot": "f1", "kind": "drop", "p": 0.5},
        {"link": "cmd", "robot": "f2", "kind": "burst", "p": 0.1, "r": 0.5},
        {"link": "cmd", "robot": "f1", "kind": "delay", "delay": 0.0, "jitter": 0.01},
    )
    assert _drops(ch1, ev1, "cmd/f1") == _drops(ch2, ev2, "cmd/f1")


def test_streams_depend_on_the_seed_and_nothing_else() -> None:
    a = {"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.3}
    assert _drops(*_channel(a, seed=1), "cmd/f1") == _drops(*_channel(a, seed=1), "cmd/f1")
    assert _drops(*_channel(a, seed=1), "cmd/f1") != _drops(*_channel(a, seed=2), "cmd/f1")


def test_a_stronger_drop_drops_a_superset() -> None:
    weak = set(
        _drops(*_channel({"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.2}), "cmd/f1")
    )
    strong = set(
        _drops(*_channel({"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.4}), "cmd/f1")
    )
    assert weak < strong


def test_faults_leave_the_sensor_noise_unchanged(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 2.0)
    clean = load_scenario(path)
    text = path.read_text() + '\n[[fault]]\nlink = "meas"\nrobot = "f1"\nkind = "drop"\np = 0.5\n'
    faulty = parse_scenario(text, "faulty.toml")
    # The leader's link is untouched and its sensors draw from their own streams, so the
    # leader moves identically until the followers' faults could matter to it (never:
    # a leader does not depend on its followers).
    a = run_in_process(clean).trajectory
    b = run_in_process(faulty).trajectory
    assert np.array_equal(a.state[:, 0], b.state[:, 0])
    assert not np.array_equal(a.state[:, 1], b.state[:, 1])


# --------------------------------------------------------------------------- live


def test_live_fault_windows_count_from_the_tick_it_is_applied() -> None:
    ch, events = _channel()
    spec = parse_fault({"link": "cmd", "robot": "*", "kind": "blackout", "start": 0.1, "end": 0.3})
    assert ch.add_live(spec, 100) == ["cmd/leader", "cmd/f1", "cmd/f2"]
    for k in range(200):
        ch.begin_tick(k)
        ch.send_cmd(k, _cmd(k))
    lost = [ev.msg_k for ev in events if ev.action == "dropped"]
    assert lost == list(range(110, 130))


def test_clear_ends_active_faults_now_and_cancels_future_ones() -> None:
    ch, events = _channel(
        {"link": "cmd", "robot": "f1", "kind": "drop", "p": 1.0},
        {"link": "cmd", "robot": "f1", "kind": "blackout", "start": 5.0, "end": 6.0},
    )
    for k in range(50):
        ch.begin_tick(k)
        ch.send_cmd(k, _cmd(k))
    assert ch.clear(50, robot="f1", link="cmd") == 1
    for k in range(50, 700):
        ch.begin_tick(k)
        ch.send_cmd(k, _cmd(k))
    lost = [ev.msg_k for ev in events if ev.action == "dropped"]
    assert lost == list(range(50))
    assert [ev.k for ev in events if ev.action == "window_end"] == [50]


# --------------------------------------------------------------------------- policy


def test_actuator_holds_for_the_hold_time_then_brakes() -> None:
    act = Actuator("hold-brake", hold_ticks=3, accel_limit=2.0, dt=DT)
    first = act.apply(0, "f1", _cmd(0), 0, False, 1.0)
    assert (first.mode, first.age, first.transition) == (FALLBACK_NONE, 0, None)
    modes = [act.apply(k, "f1", None, -1, False, 1.0) for k in range(1, 6)]
    assert [m.mode for m in modes] == [FALLBACK_HOLD] * 3 + [FALLBACK_BRAKE] * 2
    assert [m.age for m in modes] == [1, 2, 3, -1, -1]
    assert modes[0].cmd.a == 0.1 and modes[0].cmd.k == 1  # the held command, restamped
    assert modes[3].cmd.a == -2.0 and modes[3].cmd.omega == 0.0  # -v/dt, clipped
    resumed = act.apply(6, "f1", _cmd(4), 4, True, 1.0)
    assert (resumed.mode, resumed.age, resumed.tainted, resumed.transition) == (
        FALLBACK_NONE,
        2,
        True,
        "resumed",
    )


def test_abort_policy_raises_on_the_first_missing_command() -> None:
    act = Actuator("abort", hold_ticks=3, accel_limit=2.0, dt=DT)
    act.apply(0, "f1", _cmd(0), 0, False, 1.0)
    with pytest.raises(PolicyAbort, match="robot f1 has no command for tick 1"):
        act.apply(1, "f1", None, -1, False, 1.0)


# --------------------------------------------------------------------------- runs


def _with_faults(tmp_path: Path, tables: str, duration: float = 3.0) -> Path:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", duration)
    path.write_text(path.read_text() + tables)
    return path


ALL_LINK_FAULTS = """
[[fault]]
link = "cmd"
robot = "f1"
kind = "drop"
p = 0.3
[[fault]]
link = "meas"
robot = "f2"
kind = "delay"
delay = 0.05
jitter = 0.02
distribution = "normal"
[[fault]]
link = "cmd"
robot = "leader"
kind = "burst"
p = 0.05
r = 0.3
[[fault]]
link = "meas"
robot = "f1"
kind = "duplicate"
p = 0.2
[[fault]]
link = "cmd"
robot = "f2"
kind = "reorder"
p = 0.1
lag = 0.03
[[fault]]
link = "meas"
robot = "leader"
kind = "corrupt"
field = "vel.x"
p = 0.1
start = 1.0
end = 2.0
[[fault]]
link = "cmd"
robot = "f1"
kind = "corrupt"
mode = "bias"
field = "omega"
bias = 0.2
p = 0.1
[[fault]]
link = "meas"
robot = "f2"
kind = "blackout"
start = 2.0
end = 2.5
"""


def test_in_process_runs_with_faults_are_bit_identical_per_seed(tmp_path: Path) -> None:
    scn = load_scenario(_with_faults(tmp_path, ALL_LINK_FAULTS))
    a, b = run_in_process(scn), run_in_process(scn)
    assert a.trajectory.equal(b.trajectory) and a.faults == b.faults
    c = run_in_process(scn.with_overrides(seed=scn.sim.seed + 1))
    assert not a.trajectory.equal(c.trajectory)
    traj = a.trajectory
    assert (traj.age[:, 2] >= 3).sum() > 100  # f2 answers 3-7 tick old measurements
    assert traj.tainted[:, 1].any() and not traj.tainted[:, 0].any()
    assert (traj.fallback[:, 1] == FALLBACK_HOLD).any()


def test_a_killed_agent_is_held_then_braked_until_it_restarts(tmp_path: Path) -> None:
    tables = (
        '\n[[fault]]\nrobot = "f1"\nkind = "kill"\nstart = 0.5\nrestart_after = 1.0\n'
        '[[fault]]\nrobot = "f2"\nkind = "freeze"\nstart = 2.0\nend = 2.2\n'
    )
    traj = run_in_process(load_scenario(_with_faults(tmp_path, tables))).trajectory
    hold = round(0.5 / DT)
    f1 = traj.fallback[:, 1]
    # The last command took effect at tick 49; it is held while k - 49 <= hold.
    assert (f1[50 : 49 + hold + 1] == FALLBACK_HOLD).all()
    assert (f1[49 + hold + 1 : 150] == FALLBACK_BRAKE).all()
    assert (f1[150:] == FALLBACK_NONE).all() and (f1[:50] == FALLBACK_NONE).all()
    assert (traj.fallback[200:220, 2] == FALLBACK_HOLD).all()
    assert (traj.fallback[220:, 2] == FALLBACK_NONE).all()


# --------------------------------------------------------------------------- schema


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('link = "cmd"\nrobot = "f1"\nkind = "drop"\np = 1.5', r"fault\[0\]\.p: must be <= 1"),
        ('link = "cmd"\nrobot = "ghost"\nkind = "drop"\np = 0.1', r"'ghost' names no robot"),
        ('link = "air"\nrobot = "f1"\nkind = "drop"\np = 0.1', r"fault\[0\]\.link"),
        ('link = "cmd"\nrobot = "f1"\nkind = "dorp"', r"'kind' must be one of"),
        ('link = "cmd"\nrobot = "f1"\nkind = "blackout"', r"fault\[0\]\.end: required"),
        ('link = "cmd"\nrobot = "f1"\nkind = "delay"\ndelai = 0.1', r"did you mean 'delay'"),
        ('link = "cmd"\nrobot = "f1"\nkind = "corrupt"\nfield = "x"', r"must be one of a, omega"),
        ('link = "cmd"\nrobot = "f1"\nkind = "drop"\np = 0.1\nstart = 99.0', r"before the end"),
        ('robot = "*"\nkind = "kill"', r"names one robot, not"),
        ('robot = "f1"\nkind = "freeze"\nstart = 1.0', r"fault\[0\]\.end: required"),
        ('link = "cmd"\nrobot = "f1"\nkind = "drop"\np = 0.1\nstart = 2.0\nend = 1.0', "after"),
        (
            'robot = "f1"\nkind = "kill"\nstart = 1.0\n[[fault]]\nrobot = "f1"\n'
            'kind = "freeze"\nstart = 2.0\nend = 3.0',
            r"fault\[1\]\.start: overlaps fault\[0\] on agent f1",
        ),
        (  # distinct in seconds, the same tick
            'robot = "f1"\nkind = "freeze"\nstart = 1.009\nend = 1.5\n[[fault]]\nrobot = "f1"\n'
            'kind = "kill"\nstart = 1.004\nrestart_after = 0.004',
            r"overlaps fault\[0\] on agent f1",
        ),
        ('link = "meas"\nrobot = "f1"\nkind = "blackout"\nstart = 1.001\nend = 1.009', "one tick"),
        ('robot = "f1"\nkind = "freeze"\nstart = 1.0\nend = 99.0', "within the run"),
        ('link = "cmd"\nrobot = "f1"\nkind = "delay"\ndelay = 1e308', r"must be <= 3\.2e\+07"),
        ('robot = "f1"\nkind = "kill"\nstart = 1.0\nrestart_after = 1e300', r"must be <= "),
    ],
)
def test_bad_fault_tables_give_one_line_naming_the_field(table: str, message: str) -> None:
    text = (SCENARIOS / "paper-5.2-formation-case2-printed.toml").read_text()
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(text + "\n[[fault]]\n" + table + "\n", "x.toml")
    assert "\n" not in str(info.value)


def test_a_delay_on_either_link_gives_the_same_run(tmp_path: Path) -> None:
    # The laws are memoryless, so L seconds on the way in or on the way back delay the
    # same command by the same ticks: the two runs must agree bit for bit.
    runs = []
    for link in ("meas", "cmd"):
        (tmp_path / link).mkdir()
        table = f'\n[[fault]]\nlink = "{link}"\nrobot = "*"\nkind = "delay"\ndelay = 0.07\n'
        runs.append(run_in_process(load_scenario(_with_faults(tmp_path / link, table, 2.0))))
    assert runs[0].trajectory.equal(runs[1].trajectory)
    assert (runs[0].trajectory.age[10:] == 7).all()


def test_process_faults_that_touch_act_in_the_order_of_time() -> None:
    text = (SCENARIOS / "paper-5.2-formation-case2-printed.toml").read_text() + (
        '\n[[fault]]\nrobot = "f1"\nkind = "freeze"\nstart = 2.0\nend = 2.5\n'
        '[[fault]]\nrobot = "f1"\nkind = "freeze"\nstart = 1.0\nend = 2.0\n'
        '[[fault]]\nrobot = "f2"\nkind = "kill"\nstart = 2.0\n'
        '[[fault]]\nrobot = "f2"\nkind = "kill"\nstart = 1.0\nrestart_after = 1.0\n'
    )
    scn = parse_scenario(text, "touch.toml")
    acts = process_actions(scn.faults, scn.sim.dt, scn.ticks)
    assert [(a.robot, a.action) for a in acts[200]] == [
        ("f1", "thaw"),
        ("f2", "restart"),
        ("f1", "freeze"),
        ("f2", "kill"),
    ]


def test_clear_counts_only_the_faults_that_had_begun() -> None:
    ch, _ = _channel(
        {"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.5},
        {"link": "cmd", "robot": "f1", "kind": "blackout", "start": 0.5, "end": 0.6},
    )
    for k in range(50):
        ch.begin_tick(k)
    assert ch.clear(50) == 1  # the blackout would have begun at tick 50, and now never will
