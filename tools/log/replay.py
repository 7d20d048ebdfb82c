"""``platoon replay FILE``: publish a recorded session back onto the bus, with its timing.

Like ``ros2 bag play``: every selected message of an MCAP log written by ``platoon record``
is put on its recorded key again, spaced by the gaps between the log times (sim time),
scaled by ``--rate``. Viewers, recorders and tests subscribe to the replay as they would to
a live run.

- Order: the messages of each key keep their recorded order; keys are merged by log time
  (ties keep file order).
- Timing: message ``i`` is due at ``t0 + (log_time_i - first_log_time) / rate`` on
  :func:`time.monotonic`, where ``first_log_time`` is the first selected message (so
  ``--start`` does not wait for the skipped part). The wait is a ``select`` on a wake-up
  pipe with a timeout (signals, the matching listeners and Enter all write to or are
  watched with it), never a busy loop. A message that is late is sent at once.
- Run id: by default the replay publishes under a fresh run id ``replay-<6 hex>``, so it
  never collides with a live run; the key prefix ``platoon/<run>/`` and the ``run`` field
  inside each msgpack payload are rewritten (the field's bytes are spliced, so the rest of
  the payload stays byte-identical). ``--run same`` keeps the recorded id and the payloads
  byte for byte.
- Liveliness: the recorder's liveliness records (keys ``.../alive/...``) are not data a
  publisher ever put, so they are skipped; the replay declares no liveliness tokens.
- QoS: each key is published with its class's QoS (:mod:`platoon.protocol.bus`): ``meas`` with
  ``MEAS_QOS``, ``cmd`` with ``CMD_QOS``, everything else with ``DATA_QOS``.
- ``--wait-subscribers N``: Zenoh's matching status says whether *some* subscriber matches
  a publisher, not how many. The replay waits (event-based, on matching listeners) until
  some subscriber matches one of its keys and, for ``N > 1``, until ``N`` remote sessions
  are connected to it (transport events; so ``N > 1`` needs ``--listen``).
- Ctrl-C: with a terminal on stdin the first Ctrl-C pauses ("Enter resumes, Ctrl-C again
  stops"), a second one stops; without one, Ctrl-C or SIGTERM stops at once. The session is
  always closed; exit 0 after a complete replay, 130 when stopped.

With ``--agent ID`` the command is a regression replay instead
(:mod:`platoon.tools.log.regression`):
robot ID's recorded measurements go, tick by tick, to a fresh controller, and its commands
are compared with the recorded ones bit for bit.
"""

from __future__ import annotations

import logging
import os
import queue
import secrets
import select
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import click

log = logging.getLogger("platoon.replay")

__all__ = [
    "Control",
    "Plan",
    "Progress",
    "ReplayResult",
    "fresh_run_id",
    "plan_replay",
    "play",
    "rewrite_run",
    "summary_line",
    "wait_for_subscribers",
]

#: Prefix of the fresh run ids a replay uses by default.
REPLAY_PREFIX = "replay-"
#: Key class of the recorder's liveliness records, which are never republished.
ALIVE_CLASS = "alive"
#: Messages between two progress-bar updates (also updated before every wait).
_PROGRESS_EVERY = 256


# --------------------------------------------------------------------------- payloads


def rewrite_run(payload: bytes, run: str) -> bytes:
    """``payload`` with the value of its top-level ``run`` string field replaced by ``run``.

    Only those bytes change: the new value is spliced in, so every other byte (field
    order, float widths, integer encodings) is the recording's. A payload that is not a
    msgpack map, or has no ``run`` string, is returned unchanged.
    """
    import msgpack

    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
    unpacker.feed(payload)
    spans: list[tuple[int, int]] = []
    try:
        n = unpacker.read_map_header()
        for _ in range(n):
            key = unpacker.unpack()
            begin = unpacker.tell()
            if key == "run":
                value = unpacker.unpack()
                if isinstance(value, str):
                    spans.append((begin, unpacker.tell()))
            else:
                unpacker.skip()
    except (ValueError, TypeError, msgpack.exceptions.UnpackException):
        return payload
    if not spans:
        return payload
    packed = msgpack.packb(run, use_bin_type=True)
    out = payload
    for begin, end in reversed(spans):
        out = out[:begin] + packed + out[end:]
    return out


def qos_for(key_class: str) -> dict[str, Any]:
    """The publisher QoS of a key class (the first segment after ``platoon/<run>/``)."""
    from platoon.protocol.bus import CMD_QOS, DATA_QOS, MEAS_QOS

    if key_class == "meas":
        return MEAS_QOS
    if key_class == "cmd":
        return CMD_QOS
    return DATA_QOS


# --------------------------------------------------------------------------- selection


@dataclass(frozen=True, slots=True)
class Item:
    """One message to publish: its log time, its (rewritten) key and payload."""

    log_time: int
    key: str
    data: bytes


@dataclass
class Plan:
    """What a replay publishes, in order, computed before the first message goes out."""

    run: str
    recorded_runs: list[str]
    items: list[Item]
    keys: list[str]
    skipped_alive: int = 0
    skipped_other: int = 0

    @property
    def first_log_time(self) -> int:
        return self.items[0].log_time

    @property
    def last_log_time(self) -> int:
        return max(item.log_time for item in self.items)


def plan_replay(
    messages: Iterable[Any],
    *,
    run: str | None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    include: Sequence[str] = (),
    exclude: Sequence[str] = (),
) -> Plan:
    """Select, order and rewrite the messages of a log.

    Parameters
    ----------
    messages
        :class:`platoon.tools.log.reader.LoggedMessage` in file order.
    run
        The run id to publish under, or None to keep each message's recorded id.
    start_ns, end_ns
        Keep messages with ``start_ns <= log_time <= end_ns`` (None: unbounded).
    include, exclude
        :func:`fnmatch.fnmatchcase` globs on the key after ``platoon/<run>/``: a message is
        kept if it matches some ``include`` glob (or there are none) and no ``exclude`` glob
        (:func:`platoon.tools.log.selection.key_selected`, shared with ``platoon cat``).
    """
    from platoon.protocol.keys import PREFIX
    from platoon.tools.log.selection import in_window, key_selected, log_order, split_topic

    per_topic: dict[str, list[tuple[int, int, tuple[str, Any]]]] = {}
    skipped_alive = skipped_other = 0
    recorded: set[str] = set()
    for index, msg in enumerate(messages):
        split = split_topic(msg.topic)
        if split is None:
            skipped_other += 1
            continue
        rec_run, rest = split
        if rest.split("/", 1)[0] == ALIVE_CLASS:
            skipped_alive += 1
            continue
        recorded.add(rec_run)
        if not in_window(msg.log_time, start_ns, end_ns):
            continue
        if not key_selected(rest, include, exclude):
            continue
        per_topic.setdefault(msg.topic, []).append((msg.log_time, index, (rest, msg)))
    items: list[Item] = []
    keys: dict[str, None] = {}
    for log_time, _, (rest, msg) in log_order(per_topic.values()):
        if run is None:
            key, data = msg.topic, msg.data
        else:
            key, data = f"{PREFIX}/{run}/{rest}", rewrite_run(msg.data, run)
        keys.setdefault(key, None)
        items.append(Item(log_time=log_time, key=key, data=data))
    return Plan(
        run=run if run is not None else ",".join(sorted(recorded)),
        recorded_runs=sorted(recorded),
        items=items,
        keys=list(keys),
        skipped_alive=skipped_alive,
        skipped_other=skipped_other,
    )


# --------------------------------------------------------------------------- control


class Control:
    """Stop/pause state, set by signals, Enter and Zenoh callbacks; one wake-up pipe.

    Signal handlers and Zenoh callbacks only set flags or enqueue, and write a byte to the
    pipe (the signal module does it for signals, via :func:`signal.set_wakeup_fd`); the
    main loop waits with :func:`select.select` on the pipe (and on stdin while paused).
    """

    def __init__(self, interactive: bool) -> None:
        self.interactive = interactive
        self.pausable = False
        self.paused = False
        self.stop = False
        self.events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        self._previous: dict[int, Any] = {}
        self._previous_fd: int | None = None

    def install(self) -> None:
        self._previous_fd = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)
        # Also when SIGINT was inherited as ignored (a job started with `&` by a script):
        # a replay is stopped with SIGINT or SIGTERM however it was started.
        for s in (signal.SIGINT, signal.SIGTERM):
            self._previous[s] = signal.signal(s, self._on_signal)

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()
        if self._previous_fd is not None:
            signal.set_wakeup_fd(self._previous_fd)
            self._previous_fd = None
        for fd in (self._r, self._w):
            os.close(fd)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if signum == signal.SIGINT and self.interactive and self.pausable and not self.paused:
            self.paused = True
        else:
            self.stop = True

    def _poke(self) -> None:
        try:
            os.write(self._w, b"\0")
        except (BlockingIOError, OSError):
            pass  # the pipe is full: the main loop is awake anyway

    def sink(self, tag: str) -> Callable[[Any], None]:
        """A Zenoh callback that only enqueues ``(tag, item)`` and wakes the main loop."""
        put = self.events.put
        poke = self._poke

        def callback(item: Any) -> None:
            put((tag, item))
            poke()

        return callback

    def wait(self, timeout: float | None) -> None:
        """Sleep until ``timeout`` (None: forever), a signal, an event, or Enter (paused)."""
        fds: list[Any] = [self._r]
        watch_stdin = self.paused and self.interactive
        if watch_stdin:
            fds.append(sys.stdin)
        ready, _, _ = select.select(fds, [], [], None if timeout is None else max(0.0, timeout))
        if self._r in ready:
            try:
                while os.read(self._r, 4096):
                    pass
            except BlockingIOError:
                pass
        if watch_stdin and sys.stdin in ready:
            line = sys.stdin.readline()
            if not line:  # EOF on stdin: nothing can resume a later pause
                self.interactive = False
            self.paused = False


# --------------------------------------------------------------------------- replay


@dataclass
class ReplayResult:
    """What a replay did."""

    published: int = 0
    passes: int = 0
    stopped: bool = False
    wall_s: float = 0.0
    max_log_time: int | None = None
    keys: set[str] = field(default_factory=set)


class Progress:
    """A rich progress bar on stderr (only when stderr is a terminal), or nothing."""

    def __init__(self, enabled: bool, total: int) -> None:
        self.progress: Any = None
        self.task: Any = None
        self.total = total
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("sim {task.fields[sim]:.3f} s"),
            TimeElapsedColumn(),
            console=Console(stderr=True),
        )
        self.task = self.progress.add_task("replay", total=total, sim=0.0)
        self.progress.start()

    def update(self, done: int, sim_s: float, description: str | None = None) -> None:
        if self.progress is not None:
            kwargs: dict[str, Any] = {"completed": done, "sim": sim_s}
            if description is not None:
                kwargs["description"] = description
            self.progress.update(self.task, **kwargs)

    def say(self, text: str) -> None:
        if self.progress is not None:
            self.progress.console.print(text, markup=False, highlight=False)
        else:
            click.echo(text, err=True)

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()


def _matching(status: Any) -> bool:
    """A matching status as a bool (the binding returns a MatchingStatus or a bool)."""
    return bool(getattr(status, "matching", status))


def wait_for_subscribers(
    session: Any,
    publishers: dict[str, Any],
    n: int,
    timeout_s: float,
    ctl: Control,
    *,
    every: bool = False,
) -> tuple[bool, str]:
    """Wait until a subscriber matches some publisher (with ``every``: each of them) and
    ``n`` remote sessions are present.

    Returns ``(ok, what)``: ok False on timeout or stop, with what was still missing.
    """
    import zenoh

    listeners = [
        pub.declare_matching_listener(ctl.sink(f"match {key}")) for key, pub in publishers.items()
    ]
    transports: Any = None
    sessions: set[str] = set()
    try:
        matching = {key: _matching(pub.matching_status) for key, pub in publishers.items()}
        if n > 1:
            transports = session.info.declare_transport_events_listener(
                ctl.sink("transport"), history=True
            )
        deadline = time.monotonic() + timeout_s
        while True:
            while True:
                try:
                    tag, item = ctl.events.get_nowait()
                except queue.Empty:
                    break
                if tag.startswith("match "):
                    matching[tag[6:]] = _matching(item)
                elif tag == "transport":
                    zid = str(item.transport.zid)
                    if item.kind == zenoh.SampleKind.PUT:
                        sessions.add(zid)
                    else:
                        sessions.discard(zid)
            have_match = all(matching.values()) if every else any(matching.values())
            if have_match and (n <= 1 or len(sessions) >= n):
                return True, ""
            if ctl.stop:
                return False, "stopped"
            left = deadline - time.monotonic()
            if left <= 0:
                if not have_match:
                    unmatched = sorted(k for k, m in matching.items() if not m)
                    what = ", ".join(unmatched) if every else "the replayed keys"
                    return False, f"no subscriber matches {what}"
                return False, f"{len(sessions)} of {n} sessions connected"
            ctl.wait(left)
    finally:
        for listener in listeners:
            listener.undeclare()
        if transports is not None:
            transports.undeclare()


def play(
    publishers: dict[str, Any],
    plan: Plan,
    *,
    rate: float,
    loop: bool,
    ctl: Control,
    progress: Progress,
) -> ReplayResult:
    """Publish the plan with its recorded timing (once, or until stopped with ``loop``)."""
    result = ReplayResult()
    first = plan.first_log_time
    items = [(item.log_time, publishers[item.key], item.data, item.key) for item in plan.items]
    total = len(items)
    begin = time.monotonic()
    ctl.pausable = True
    try:
        while True:
            result.passes += 1
            progress.update(0, first / 1e9, f"pass {result.passes}" if loop else "replay")
            t0 = time.monotonic()
            high = first
            for i, (log_time, pub, data, key) in enumerate(items):
                if log_time > high:
                    high = log_time
                while True:
                    if ctl.stop:
                        result.stopped = True
                        return result
                    if ctl.paused:
                        progress.update(i, high / 1e9)
                        if ctl.interactive:
                            progress.say("paused: Enter resumes, Ctrl-C again stops")
                        paused_at = time.monotonic()
                        while ctl.paused and not ctl.stop:
                            ctl.wait(None)
                        t0 += time.monotonic() - paused_at
                        continue
                    delay = t0 + (high - first) / 1e9 / rate - time.monotonic()
                    if delay <= 0:
                        break
                    progress.update(i, high / 1e9)
                    ctl.wait(delay)
                pub.put(data)
                result.published += 1
                result.keys.add(key)
                if result.max_log_time is None or log_time > result.max_log_time:
                    result.max_log_time = log_time
                if i % _PROGRESS_EVERY == 0:
                    progress.update(i + 1, high / 1e9)
            progress.update(total, high / 1e9)
            if not loop:
                return result
    finally:
        ctl.pausable = False
        result.wall_s = time.monotonic() - begin


def fresh_run_id() -> str:
    """A new run id ``replay-<6 hex>``."""
    return f"{REPLAY_PREFIX}{secrets.token_hex(3)}"


def summary_line(run: str, plan: Plan, result: ReplayResult, rate: float) -> str:
    first = plan.first_log_time / 1e9
    last = (result.max_log_time if result.max_log_time is not None else plan.first_log_time) / 1e9
    if result.passes == 0:
        return f"platoon-replay {run}: stopped while waiting for subscribers, 0 messages published"
    passes = f" in {result.passes} passes" if result.passes > 1 else ""
    verb = "stopped after" if result.stopped else "published"
    return (
        f"platoon-replay {run}: {verb} {result.published} messages on {len(result.keys)} keys"
        f"{passes}, sim {first:.3f}-{last:.3f} s ({last - first:.3f} s), "
        f"wall {result.wall_s:.3f} s at rate {rate:g}"
    )
