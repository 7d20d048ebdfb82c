"""``platoon replay FILE``: a recorded session republished onto a real Zenoh bus.

One short distributed run is recorded per module; every test then starts ``platoon replay``
as a real process and subscribes to it from a real Zenoh client session. Every wait is
event-based (a line, a sample, a closed transport, a process exit) and bounded. Timing is
only checked as a lower bound: machines are noisy.
"""

from __future__ import annotations

import os
import pty
import re
import signal
import subprocess
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh
from helpers import Child, platoon_argv, reserve_endpoint

from platoon.protocol.bus import Inbox
from platoon.protocol.wire import decode_event, decode_state
from platoon.tools.bus.config import client_config, hub_config
from platoon.tools.log.reader import open_log

#: Bound on any one wait of a test (a line, the samples of a replay, an exit).
WAIT_S = 20.0


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def recording(recorded_case2: Path) -> dict[str, Any]:
    """The shared recorded run (``conftest.recorded_case2``): its path, run id and messages."""
    log = open_log(recorded_case2 / "session.mcap")
    assert log.complete
    return {"path": log.path, "run": log.run["run"], "messages": log.messages}


def _rest(topic: str) -> str:
    """The key after ``platoon/<run>/``."""
    return topic.split("/", 2)[2]


def _expected(
    recording: dict[str, Any], select, start: float | None = None, end: float | None = None
) -> dict[str, list[Any]]:
    """The recorded messages per key part (``state/f1``…) that a replay should send."""
    out: dict[str, list[Any]] = defaultdict(list)
    for m in recording["messages"]:
        rest = _rest(m.topic)
        if start is not None and m.log_time < round(start * 1e9):
            continue
        if end is not None and m.log_time > round(end * 1e9):
            continue
        if select(rest):
            out[rest].append(m)
    return dict(out)


#: Payload of the test's own barrier sample (not msgpack map, so never a replayed payload).
BARRIER = b"test-barrier"


class Subscriber:
    """A Zenoh session of the test with one subscriber feeding an :class:`Inbox`.

    Zenoh runs each Python callback in its own thread, so the subscriber's samples and the
    transport events are not ordered with each other; :meth:`until_closed` orders them
    with a barrier sample put through the same subscriber.
    """

    def __init__(self, conf: zenoh.Config, selector: str) -> None:
        self.selector = selector
        self.inbox = Inbox()
        self.session = zenoh.open(conf)
        self.transports = self.session.info.declare_transport_events_listener(
            self.inbox.sink("transport"), history=False
        )
        self.sub = self.session.declare_subscriber(selector, self.inbox.sink("data"))
        #: ``(key, payload, monotonic time received)`` in arrival order.
        self.got: list[tuple[str, bytes, float]] = []
        self.barriers = 0

    def _next(self, deadline: float, what: str) -> tuple[str, Any]:
        left = deadline - time.monotonic()
        got = self.inbox.get(max(0.0, left))
        if got is None:
            raise AssertionError(f"timed out waiting for {what}; {len(self.got)} samples so far")
        if got[0] == "data":
            sample = got[1]
            payload = sample.payload.to_bytes()
            if payload == BARRIER:
                self.barriers += 1
            else:
                self.got.append((str(sample.key_expr), payload, time.monotonic()))
        return got

    def until_closed(self, timeout: float = WAIT_S) -> list[tuple[str, bytes, float]]:
        """Every sample the replay sent, once its session has closed its transport to us.

        The replay's samples travel on that transport ahead of its close, so they were all
        handed to the subscriber's callback thread before the close event; a barrier put
        after the close event comes out of that thread after all of them.
        """
        deadline = time.monotonic() + timeout
        while True:
            tag, item = self._next(deadline, "the replay to close its session")
            if tag == "transport" and item.kind == zenoh.SampleKind.DELETE:
                break
        barrier_key = self.selector.replace("**", "test-barrier").replace("*", "test-barrier")
        self.session.put(barrier_key, BARRIER)
        while self.barriers == 0:
            self._next(deadline, "the barrier sample")
        return self.got

    def until(self, predicate, timeout: float = WAIT_S, what: str = "a sample") -> None:
        """Receive until ``predicate(self.got)`` holds."""
        deadline = time.monotonic() + timeout
        while not predicate(self.got):
            self._next(deadline, what)

    def close(self) -> None:
        self.sub.undeclare()
        self.transports.undeclare()
        self.session.close()


class TtyChild(Child):
    """A :class:`Child` whose stdin is ``stdin`` (a terminal) instead of /dev/null."""

    def __init__(self, argv: list[str], stdin: int) -> None:
        import queue
        import threading

        self.argv = argv
        self.proc = subprocess.Popen(
            argv, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.lines = queue.SimpleQueue()
        self.out, self.err = [], []
        for stream, name, sink in (
            (self.proc.stdout, "out", self.out),
            (self.proc.stderr, "err", self.err),
        ):
            threading.Thread(target=self._pump, args=(stream, name, sink), daemon=True).start()


def _replay(recording: dict[str, Any], endpoint: str, *args: str) -> Child:
    return Child(
        platoon_argv(
            "replay",
            str(recording["path"]),
            "--listen",
            endpoint,
            "--wait-subscribers",
            "1",
            *args,
        )
    )


def _run_id_of(line: str) -> str:
    match = re.match(r"platoon-replay (\S+): ", line)
    assert match, line
    return match.group(1)


def _one_line_error(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    assert lines[0].startswith("platoon: error: replay: "), lines[0]
    return lines[0]


# --------------------------------------------------------------------------- tests


def test_state_window_at_rate_10_under_a_fresh_run_id(recording: dict[str, Any]) -> None:
    endpoint = reserve_endpoint()
    child = _replay(
        recording, endpoint, "--keys", "state/*", "--start", "1", "--end", "2", "--rate", "10"
    )
    try:
        run = _run_id_of(child.wait_line("waiting for 1 subscriber", WAIT_S))
        assert re.fullmatch(r"replay-[0-9a-f]{6}", run), run
        sub = Subscriber(client_config([endpoint]), f"platoon/{run}/**")
        try:
            got = sub.until_closed()
        finally:
            sub.close()
        assert child.wait(WAIT_S) == 0, child.err
    finally:
        child.kill()

    expected = _expected(recording, lambda rest: rest.startswith("state/"), 1.0, 2.0)
    assert sorted(expected) == ["state/f1", "state/f2", "state/leader"]
    assert all(len(v) == 101 for v in expected.values())  # ticks 100..200
    received: dict[str, list[bytes]] = defaultdict(list)
    for key, payload, _ in got:
        assert key.startswith(f"platoon/{run}/"), key
        received[_rest(key)].append(payload)
    assert sorted(received) == sorted(expected)
    for rest, msgs in expected.items():
        assert len(received[rest]) == len(msgs), rest
        for m, payload in zip(msgs, received[rest], strict=True):
            want = msgpack.unpackb(m.data, raw=False)
            have = msgpack.unpackb(payload, raw=False)
            assert want["run"] == recording["run"] and have["run"] == run
            assert {**want, "run": run} == have
            assert list(have) == list(want)  # same fields in the same order
            decode_state(payload, run=run, robot=rest.split("/")[1])
    # Rate 10: 1 sim second takes at least 0.1 s of wall time (only a lower bound).
    final = child.out[-1]
    assert "published 303 messages on 3 keys" in final, final
    assert float(re.search(r"wall ([0-9.]+) s", final).group(1)) >= 0.1
    assert got[-1][2] - got[0][2] >= 0.05


def test_same_run_is_byte_identical_and_exclude_drops_keys(recording: dict[str, Any]) -> None:
    endpoint = reserve_endpoint()
    run = recording["run"]
    child = _replay(
        recording,
        endpoint,
        "--run",
        "same",
        "--exclude",
        "meas/*",
        "--exclude",
        "cmd/*",
        "--end",
        "0.5",
        "--rate",
        "10",
    )
    try:
        assert _run_id_of(child.wait_line("waiting for 1 subscriber", WAIT_S)) == run
        sub = Subscriber(client_config([endpoint]), f"platoon/{run}/**")
        try:
            got = sub.until_closed()
        finally:
            sub.close()
        assert child.wait(WAIT_S) == 0, child.err
    finally:
        child.kill()

    def kept(rest: str) -> bool:
        return rest.split("/")[0] not in ("meas", "cmd", "alive")

    expected = _expected(recording, kept, None, 0.5)
    assert "events" in expected and "agent/f1/gains" in expected and "state/f1" in expected
    received: dict[str, list[bytes]] = defaultdict(list)
    for key, payload, _ in got:
        received[_rest(key)].append(payload)
    # Nothing excluded and no liveliness record (there are some at t = 0) came through.
    assert not [k for k in received if k.split("/")[0] in ("meas", "cmd", "alive")]
    assert any(
        _rest(m.topic).startswith("alive/") and m.log_time == 0 for m in recording["messages"]
    )
    assert sorted(received) == sorted(expected)
    for rest, msgs in expected.items():
        assert received[rest] == [m.data for m in msgs], rest  # byte for byte, in order
    assert decode_event(received["events"][0], run=run).kind == "start"


def test_connect_to_a_hub_and_replay_the_events(recording: dict[str, Any]) -> None:
    endpoint = reserve_endpoint()
    # The test's session is the hub; the replay joins it as a client.
    sub = Subscriber(hub_config([endpoint]), "platoon/hubtest/events")
    try:
        child = Child(
            platoon_argv(
                "replay",
                str(recording["path"]),
                "--connect",
                endpoint,
                "--run",
                "hubtest",
                "--keys",
                "events",
                "--wait-subscribers",
                "1",
                "--rate",
                "100",
            )
        )
        try:
            got = sub.until_closed()
            assert child.wait(WAIT_S) == 0, child.err
        finally:
            child.kill()
    finally:
        sub.close()
    kinds = [decode_event(payload, run="hubtest").kind for _, payload, _ in got]
    want = [
        msgpack.unpackb(m.data)["kind"]
        for m in recording["messages"]
        if m.topic.endswith("/events")
    ]
    assert kinds == want and kinds[0] == "start" and "stop" in kinds


def test_loop_repeats_until_sigint(recording: dict[str, Any]) -> None:
    endpoint = reserve_endpoint()
    child = _replay(
        recording,
        endpoint,
        "--run",
        "looptest",
        "--keys",
        "state/leader",
        "--end",
        "0.2",
        "--rate",
        "10",
        "--loop",
    )
    per_pass = 21  # ticks 0..20
    try:
        child.wait_line("waiting for 1 subscriber", WAIT_S)
        sub = Subscriber(client_config([endpoint]), "platoon/looptest/**")
        try:
            # The second pass has begun once tick 0 comes again after the first pass.
            sub.until(lambda got: len(got) > per_pass, what="the second pass")
            child.proc.send_signal(signal.SIGINT)
            assert child.wait(WAIT_S) == 130, child.err
            got = sub.until_closed()
        finally:
            sub.close()
    finally:
        child.kill()
    ticks = [msgpack.unpackb(payload)["k"] for _, payload, _ in got]
    assert len(ticks) > per_pass
    assert ticks == [i % per_pass for i in range(len(ticks))]  # whole passes, in order
    assert "stopped after" in child.out[-1] and "passes" in child.out[-1], child.out


def test_ctrl_c_pauses_with_a_terminal_enter_resumes_second_stops(
    recording: dict[str, Any],
) -> None:
    endpoint = reserve_endpoint()
    master, slave = pty.openpty()
    try:
        child = TtyChild(
            platoon_argv(
                "replay",
                str(recording["path"]),
                "--listen",
                endpoint,
                "--wait-subscribers",
                "1",
                "--run",
                "pausetest",
                "--keys",
                "state/leader",
                "--loop",
            ),
            stdin=slave,
        )
    finally:
        os.close(slave)
    try:
        child.wait_line("waiting for 1 subscriber", WAIT_S)
        sub = Subscriber(client_config([endpoint]), "platoon/pausetest/**")
        try:
            sub.until(lambda got: len(got) >= 1, what="the first sample")
            child.proc.send_signal(signal.SIGINT)
            child.wait_line("paused: Enter resumes, Ctrl-C again stops", WAIT_S)
            assert child.proc.poll() is None
            at_pause = len(sub.got)
            os.write(master, b"\n")
            # Resumed: many more samples than could have been in flight at the pause.
            sub.until(lambda got: len(got) >= at_pause + 20, what="samples after Enter")
            child.proc.send_signal(signal.SIGINT)
            child.wait_line("paused: Enter resumes, Ctrl-C again stops", WAIT_S)
            child.proc.send_signal(signal.SIGINT)
            assert child.wait(WAIT_S) == 130, child.err
        finally:
            sub.close()
    finally:
        child.kill()
        os.close(master)
    assert "stopped after" in child.out[-1], child.out


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("{missing}",), "No such file"),
        (("{text}",), "not a readable MCAP"),
        (("{log}", "--rate", "0"), "--rate"),
        (("{log}", "--rate", "-2"), "--rate"),
        (("{log}", "--start", "2", "--end", "1"), "after --end"),
        (("{log}", "--keys", "nothing/*"), "nothing to replay"),
        (("{log}", "--start", "100"), "nothing to replay"),
        (("{log}", "--run", "bad/id"), "run id"),
        (("{log}", "--connect", "tcp/127.0.0.1:1", "--listen", "tcp/127.0.0.1:2"), "not both"),
    ],
)
def test_bad_input_is_one_line_exit_2(
    recording: dict[str, Any], tmp_path: Path, args: tuple[str, ...], needle: str
) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file\n")
    paths = {"missing": tmp_path / "nope.mcap", "text": text, "log": recording["path"]}
    argv = [a.format(**paths) for a in args]
    res = subprocess.run(
        platoon_argv("replay", *argv, "--listen", reserve_endpoint())
        if "--connect" not in argv
        else platoon_argv("replay", *argv),
        capture_output=True,
        text=True,
        timeout=WAIT_S,
        check=False,
    )
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert needle in _one_line_error(res.stderr)
