"""The channel model, the loss policy and the fault schema, tested by their properties.

Each fault kind has its measured effect here: rates within binomial bounds, delays in
exact ticks, Gilbert–Elliott loss against its stationary rate and burst length, windows
at their ticks. The distributed runtime's agreement with these is in
``tests/test_faults_distributed.py``.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import SCENARIOS, short_scenario

from platoon.protocol.constants import MAX_FAULT_TIME_S
from platoon.protocol.errors import ScenarioError
from platoon.protocol.faults import (
    NETEM_UNSUPPORTED,
    parse_duration,
    parse_probability,
    tick_of,
    ticks_of,
)
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import load_scenario, parse_fault, parse_scenario
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, FALLBACK_NONE
from platoon.tools.bus.live_faults import request_payload
from platoon.tools.inprocess import run_in_process
from platoon.world import ticker
from platoon.world.actuator import Actuator, PolicyAbort
from platoon.world.channel import Channel, FaultEvent
from platoon.world.live_faults import Outcome, apply_request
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


def test_records_written_in_batches_equal_records_written_tick_by_tick(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Duplicated, delayed and reordered messages cross the batches' boundaries: the first
    # delivery and the first reply of each tick must be kept whatever the batch size.
    scn = load_scenario(_with_faults(tmp_path, ALL_LINK_FAULTS))
    edge = ticker.RECORD_FLUSH_TICKS
    assert scn.ticks > edge + 10
    batched = run_in_process(scn).trajectory
    # f2's measurements are 3 to 7 ticks late: some measured before the first batch's end
    # reached its agent, and were answered, after it.
    ticks = np.arange(edge, edge + 8)
    age = batched.age[ticks, 2]
    assert ((age >= 0) & (ticks - age < edge)).any(), age
    monkeypatch.setattr(ticker, "RECORD_FLUSH_TICKS", 1)
    assert run_in_process(scn).trajectory.equal(batched)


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
    # What the agents received differs (a delayed measurement arrives later), not the run.
    assert runs[0].trajectory.equal(runs[1].trajectory, records=False)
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


# --------------------------------------------------------------------------- units and names


def _decimals(seed: int, n: int) -> list[str]:
    """Decimal numerals as people type them: integers, and up to 4 decimals."""
    rng = np.random.default_rng(seed)
    out = [str(i) for i in range(0, 1001)]
    out += [f"{rng.integers(0, 100_000)}.{rng.integers(0, 10_000):04d}" for _ in range(n)]
    out += [f"{rng.integers(0, 100)}.{rng.integers(0, 10)}" for _ in range(n)]
    return out


def test_a_value_with_a_unit_is_the_double_nearest_its_decimal_value() -> None:
    assert parse_duration("30ms") == 0.03 and parse_probability("2%") == 0.02
    assert parse_duration("1.5s") == 1.5 and parse_duration("250us") == 0.00025
    assert parse_probability("0.5%") == 0.005 and parse_probability("100%") == 1.0
    # Python's float() of a decimal literal rounds once, correctly: the oracle.
    for text in _decimals(seed=3, n=2000):
        assert parse_duration(f"{text}ms") == float(f"{text}e-3"), text
        assert parse_duration(f"{text}us") == float(f"{text}e-6"), text
        if float(text) <= MAX_FAULT_TIME_S:
            assert parse_duration(f"{text}s") == parse_duration(text) == float(text), text
        if float(text) <= 100.0:
            assert parse_probability(f"{text}%") == float(f"{text}e-2"), text
    # tc's spellings, in any case, with or without a space before the unit.
    spellings = ("ms", "msec", "msecs", "MS", "Msec", " ms")
    assert {parse_duration(f"30{u}") for u in spellings} == {0.03}
    assert {parse_duration(f"2{u}") for u in ("s", "sec", "secs", "S")} == {2.0}
    assert {parse_duration(f"7{u}") for u in ("us", "usec", "usecs", "US")} == {7e-6}


def test_plain_numbers_stay_seconds_and_fractions_bit_for_bit() -> None:
    rng = np.random.default_rng(11)
    for x in [0, 1, 0.0, 1.0, 5e-324, *rng.random(2000).tolist()]:
        assert parse_probability(x) == x and type(parse_probability(x)) is float
        assert parse_duration(x) == x and type(parse_duration(x)) is float
    for x in (rng.random(500) * MAX_FAULT_TIME_S).tolist():
        assert parse_duration(x) == x


def test_a_table_with_units_parses_to_the_table_in_plain_numbers() -> None:
    plain = ALL_LINK_FAULTS
    typed = (
        plain.replace("p = 0.3\n", 'p = "30%"\n')
        .replace("delay = 0.05\n", 'delay = "50ms"\n')
        .replace("jitter = 0.02\n", 'jitter = "20 msec"\n')
        .replace("lag = 0.03\n", 'lag = "30000us"\n')
        .replace("start = 2.0\nend = 2.5\n", 'start = "2s"\nend = "2500ms"\n')
        .replace("p = 0.05\nr = 0.3\n", 'p = "5%"\nr = "30%"\n')
        .replace('kind = "drop"', 'kind = "loss"')
    )
    # Every replacement above happened: 8 values quoted, and netem's name of drop.
    assert typed.count('"') == plain.count('"') + 16 and 'kind = "loss"' in typed
    text = (SCENARIOS / "paper-5.2-formation-case2-printed.toml").read_text()
    a, b = parse_scenario(text + plain, "plain.toml"), parse_scenario(text + typed, "typed.toml")
    assert a.faults == b.faults and a == b
    assert b.faults[0].kind == "drop" and b.faults[0].p == 0.3


@pytest.mark.parametrize(
    ("table", "field", "value"),
    [
        ('kind = "delay"\ndelay = "30 parsecs"', "delay", "30 parsecs"),
        ('kind = "drop"\np = "120%"', "p", "120%"),
        ('kind = "delay"\ndelay = 0.05\njitter = "-5ms"', "jitter", "-5ms"),
        ('kind = "reorder"\np = "1%"\nlag = "0ms"', "lag", "0ms"),
        ('kind = "drop"\np = "2 %%"', "p", "2 %%"),
        ('kind = "drop"\np = "-1%"', "p", "-1%"),
        ('kind = "drop"\np = "nan"', "p", "nan"),
        ('kind = "drop"\np = 0.1\nstart = "1 min"', "start", "1 min"),
        ('kind = "drop"\np = 0.1\nend = "1e9s"', "end", "1e9s"),
        ('kind = "burst"\np = 0.1\nr = "0.2 percent"', "r", "0.2 percent"),
        ('kind = "delay"\ndelay = "30ns"', "delay", "30ns"),
        ('kind = "delay"\ndelay = "1e999999999ms"', "delay", "1e999999999ms"),
        ('kind = "drop"\np = "1e999999999%"', "p", "1e999999999%"),
    ],
)
def test_a_bad_value_names_its_field_and_the_value(table: str, field: str, value: str) -> None:
    text = (SCENARIOS / "paper-5.2-formation-case2-printed.toml").read_text()
    fault = f'\n[[fault]]\nlink = "cmd"\nrobot = "f1"\n{table}\n'
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text + fault, "x.toml")
    msg = str(info.value)
    assert msg.startswith(f"x.toml: fault[0].{field}: ") and repr(value) in msg, msg
    assert "\n" not in msg
    # The same value in a live fault (the world's parse_fault) names the field too.
    spec = {"link": "cmd", "robot": "f1"}
    spec.update(tomllib.loads(table))
    with pytest.raises(ScenarioError, match=rf"^fault: {field}: .*{re.escape(repr(value))}"):
        parse_fault(spec)


def test_a_fraction_above_one_suggests_a_percentage() -> None:
    with pytest.raises(ScenarioError, match=r"^fault: p: must be <= 1, got 2 .*write '2%'"):
        parse_fault({"link": "cmd", "robot": "f1", "kind": "drop", "p": 2})


@pytest.mark.parametrize("option", sorted(NETEM_UNSUPPORTED))
def test_what_netem_has_and_we_do_not_is_refused_by_name(option: str) -> None:
    spec = {"link": "cmd", "robot": "f1", "kind": "loss", "p": "2%", option: "25%"}
    with pytest.raises(ScenarioError, match=rf"^fault: {option}: netem's {option} is not"):
        parse_fault(spec)


def test_scheduled_faults_are_named_by_index_or_their_name() -> None:
    tables = (
        '\n[[fault]]\nlink = "cmd"\nrobot = "f1"\nkind = "drop"\np = 0.5\n'
        '[[fault]]\nrobot = "f2"\nkind = "kill"\nstart = 1.0\n'
        '[[fault]]\nlink = "meas"\nrobot = "*"\nkind = "delay"\ndelay = "20ms"\nname = "slow"\n'
    )
    text = (SCENARIOS / "paper-5.2-formation-case2-printed.toml").read_text() + tables
    scn = parse_scenario(text, "x.toml")
    ch = Channel.for_faults(ROBOTS, 7, DT, scn.faults)
    listed = ch.listing(0)
    assert [f["name"] for f in listed] == ["fault-0", "slow"]  # the kill is not a link fault
    assert listed[1]["links"] == ["meas/leader", "meas/f1", "meas/f2"]
    assert listed[1]["params"] == {"delay": 0.02, "jitter": 0.0, "distribution": "uniform"}
    assert all(f["origin"] == "scheduled" and f["state"] == "active" for f in listed)
    dup = text + '[[fault]]\nlink = "cmd"\nrobot = "f2"\nkind = "drop"\np = 0.1\nname = "fault-0"\n'
    with pytest.raises(ScenarioError, match=r"fault\[3\]\.name: duplicate name 'fault-0'"):
        parse_scenario(dup, "x.toml")


def _ctl(ch: Channel, k: int, op: str, **fields: Any) -> Outcome:
    """A live-fault request as the world gets it: encoded, decoded, applied at tick ``k``."""
    payload = request_payload("r", op, **fields)
    return apply_request(payload, run="r", k=k, dt=DT, robots=set(ROBOTS), channel=ch)


def test_named_live_faults_are_listed_and_removed_one_by_one() -> None:
    ch, events = _channel({"link": "meas", "robot": "f2", "kind": "drop", "p": 1.0, "end": 5.0})
    drop = {"link": "cmd", "robot": "f1", "kind": "drop", "p": "100%"}
    lossy = _ctl(ch, 10, "add", spec={**drop, "name": "lossy"})
    assert lossy.ok and lossy.detail == "lossy: drop on cmd/f1 from tick 10"
    other = _ctl(ch, 10, "add", spec={**drop, "robot": "*", "start": "200ms", "end": "1s"})
    assert other.detail == "drop-cmd-all-1: drop on cmd/leader, cmd/f1, cmd/f2 from tick 10"
    taken = _ctl(ch, 11, "add", spec={**drop, "name": "lossy"})
    assert not taken.ok and taken.detail == (
        "fault: name: 'lossy' is taken (a name means one fault in a run)"
    )
    listed = _ctl(ch, 12, "list")
    assert listed.ok and not listed.record and listed.detail == "3 fault(s) at tick 12"
    entries = [json.loads(text) for text in listed.faults]
    assert [(f["name"], f["origin"], f["state"]) for f in entries] == [
        ("fault-0", "scheduled", "active"),
        ("lossy", "live", "active"),
        ("drop-cmd-all-1", "live", "pending"),
    ]
    assert entries[1]["params"] == {"p": 1.0} and entries[1]["end_tick"] is None
    assert (entries[2]["start_tick"], entries[2]["end_tick"]) == (30, 110)
    assert entries[0] == {
        "name": "fault-0",
        "kind": "drop",
        "origin": "scheduled",
        "links": ["meas/f2"],
        "params": {"p": 1.0},
        "start_tick": 0,
        "end_tick": 500,
        "state": "active",
        "active": True,
    }
    for k in range(10, 40):
        if k == 20:  # at the tick boundary, before the tick's messages, as the world does
            removed = _ctl(ch, 20, "remove", name="lossy")
            assert removed.ok and removed.record
            assert (
                removed.detail
                == "removed lossy: drop on cmd/f1 at tick 20 (1 active window(s) ended)"
            )
        ch.begin_tick(k)
        ch.send_cmd(k, _cmd(k, "f1"))
    # lossy dropped f1's commands of ticks 10-19 and no more; the other one from tick 30.
    lost = [ev.k for ev in events if ev.action == "dropped" and ev.link == "cmd/f1"]
    assert lost == [*range(10, 20), *range(30, 40)]
    by = [
        ev for ev in events if ev.link == "cmd/f1" and ev.action in ("window_start", "window_end")
    ]
    assert [(ev.k, ev.action) for ev in by] == [
        (10, "window_start"),
        (20, "window_end"),
        (30, "window_start"),
    ]
    after = [json.loads(t)["name"] for t in _ctl(ch, 40, "list").faults]
    assert after == ["fault-0", "drop-cmd-all-1"]
    again = _ctl(ch, 41, "remove", name="lossy")
    assert not again.ok and again.detail == "fault: name: no fault named 'lossy' in this run"
    assert not _ctl(ch, 41, "add", spec={**drop, "name": "lossy"}).ok  # never reused
    # A scheduled fault can be ended early by its name.
    assert _ctl(ch, 42, "remove", name="fault-0").ok
    assert ch.links["meas/f2"].faults[0].end == 42
    assert (
        not _ctl(ch, 43, "list", name="x").ok
        and not _ctl(ch, 43, "remove", name="x", link="cmd").ok
    )
