"""Helpers shared by the tests: scenario paths and a CLI runner."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

from platoon.protocol.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"

#: Bound on any one CLI invocation made by a test.
CLI_TIMEOUT_S = 240


#: The ports reserved by the running test; conftest's fixture releases them after it.
RESERVED_PORTS = contextlib.ExitStack()


def reserve_endpoint(scheme: str = "tcp") -> str:
    """A loopback endpoint whose port stays reserved until the test ends
    (:func:`platoon.tools.bus.config.reserved_loopback_endpoint`): the other worker's
    tests and launchers are never given it, while the world started on it can bind it."""
    from platoon.tools.bus.config import reserved_loopback_endpoint

    return RESERVED_PORTS.enter_context(reserved_loopback_endpoint(scheme))


def scenario(name: str) -> Scenario:
    """Load ``scenarios/<name>.toml``."""
    return load_scenario(SCENARIOS / f"{name}.toml")


def run_cli(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """Run ``platoon ARGS`` as a real process, the way a user would, with a time bound
    (``env``: variables set on top of this process's environment)."""
    exe = Path(sys.executable).with_name("platoon")
    return subprocess.run(
        [str(exe), *args],
        capture_output=True,
        text=True,
        timeout=CLI_TIMEOUT_S,
        cwd=cwd,
        env=None if env is None else {**os.environ, **env},
        check=False,
    )


def platoon_argv(*args: str) -> list[str]:
    """``platoon ARGS`` with the ``platoon`` of the running interpreter."""
    return [str(Path(sys.executable).with_name("platoon")), *args]


def launcher_argv(path: Path, out: Path, endpoint: str, run: str, *extra: str) -> list[str]:
    """``platoon run PATH`` as the tests watch it: quiet, no plots, on a known endpoint and
    run id (a ``BusProbe`` can follow it), NOT VERIFIED allowed."""
    return platoon_argv(
        "run", "--allow-not-verified", str(path), "--out", str(out), "--no-plots", "-q",
        "--listen", endpoint, "--run", run, *extra,
    )  # fmt: skip


def short_scenario(tmp_path: Path, name: str, duration: float, **replacements: str) -> Path:
    """A copy of ``scenarios/<name>.toml`` with ``duration`` (and text replacements)."""
    text = (SCENARIOS / f"{name}.toml").read_text()
    lines = [
        f"duration = {duration}" if ln.startswith("duration = ") else ln for ln in text.splitlines()
    ]
    text = "\n".join(lines) + "\n"
    for old, new in replacements.items():
        text = text.replace(old, new)
    path = tmp_path / f"{name}-{duration:g}s.toml"
    path.write_text(text)
    return path


class Child:
    """A child process whose stdout and stderr lines are collected by threads.

    :meth:`wait_line` waits for a line event, never by sleeping.
    """

    def __init__(self, argv: list[str], env: dict[str, str] | None = None) -> None:
        import queue
        import threading

        self.argv = argv
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.lines: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
        self.out: list[str] = []
        self.err: list[str] = []
        for stream, name, sink in (
            (self.proc.stdout, "out", self.out),
            (self.proc.stderr, "err", self.err),
        ):
            threading.Thread(target=self._pump, args=(stream, name, sink), daemon=True).start()

    def _pump(self, stream, name: str, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))
            self.lines.put((name, line.rstrip("\n")))
        self.lines.put((name, "\0eof"))

    def wait_line(self, needle: str, timeout: float) -> str:
        """Wait for a line containing ``needle`` on stdout or stderr."""
        import queue
        import time

        deadline = time.monotonic() + timeout
        eofs = 0
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"no line with {needle!r} within {timeout} s from {self.argv}: {self.err[-5:]}"
                )
            try:
                _, line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if line == "\0eof":
                eofs += 1
                if eofs == 2:
                    raise AssertionError(f"{self.argv} ended without {needle!r}: {self.err[-5:]}")
                continue
            if needle in line:
                return line

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def dump_stacks(self, timeout: float) -> None:
        """Have a running child print every thread's stack to its stderr, then kill it and
        read its output to the end (for a failure report: where was it stuck?).

        ``faulthandler`` writes the whole dump from its signal handler, so once its first
        line has arrived the rest is in the pipe before the kill.
        """
        import queue
        import signal

        from platoon.tools.console import STACK_DUMP_SIGNAL

        if self.proc.poll() is not None or STACK_DUMP_SIGNAL is None:
            return
        self.proc.send_signal(STACK_DUMP_SIGNAL)
        try:
            self.wait_line("(most recent call first)", timeout)
        except AssertionError:
            pass  # no dump came: report what there is
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=timeout)
        eofs = 0
        while eofs < 2:  # both pumps have read to the end
            try:
                _, line = self.lines.get(timeout=timeout)
            except queue.Empty:
                return
            eofs += line == "\0eof"

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


class BusProbe:
    """A Zenoh client session of the test, connected to a world, that waits on events."""

    def __init__(self, endpoint: str, run: str) -> None:
        import zenoh

        from platoon.protocol.bus import Inbox
        from platoon.protocol.keys import RunKeys
        from platoon.tools.bus.config import client_config

        self.keys = RunKeys(run)
        self.run = run
        self.inbox = Inbox()
        self.session = zenoh.open(client_config([endpoint]))
        self.subs = [
            self.session.declare_subscriber(self.keys.events, self.inbox.sink("event")),
            self.session.declare_subscriber(f"{self.keys.root}/state/*", self.inbox.sink("state")),
        ]
        self.events: list[tuple[str, str | None, int]] = []

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()

    def __enter__(self) -> BusProbe:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait(self, predicate, timeout: float, what: str):
        """Wait until ``predicate(tag, decoded)`` is true for some message; return it."""
        import time

        from platoon.protocol.wire import ProtocolError, decode_event, decode_state

        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"timed out after {timeout} s waiting for {what}; events: {self.events}"
                )
            got = self.inbox.get(left)
            if got is None:
                continue
            tag, sample = got
            payload = sample.payload.to_bytes()
            try:
                if tag == "event":
                    msg = decode_event(payload, run=self.run)
                    self.events.append((msg.kind, msg.robot, msg.k))
                else:
                    msg = decode_state(payload, run=self.run)
            except ProtocolError:
                continue  # not the world's: a test that fuzzes the bus sent it
            if predicate(tag, msg):
                return msg

    def wait_event(self, kind: str, robot: str | None = None, timeout: float = 60.0):
        return self.wait(
            lambda tag, m: (
                tag == "event" and m.kind == kind and (robot is None or m.robot == robot)
            ),
            timeout,
            f"event {kind} {robot or ''}",
        )

    def wait_tick(self, k: int, timeout: float = 60.0):
        return self.wait(lambda tag, m: tag == "state" and m.k >= k, timeout, f"tick {k}")
