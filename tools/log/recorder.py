"""``platoon record``: write every message of a run's bus traffic to an MCAP file.

The recorder is a client session subscribed to ``platoon/<run>/**`` and to the run's
liveliness tokens. It declares its own token, ``platoon/<run>/alive/recorder``, only
after its subscriptions are in place; a world started with ``--expect-recorder`` waits for
that token before tick 0, so the log starts at the run's first message.

Loss accounting: each publisher numbers its messages per key from 0 (protocol/wire.py).
The recorder counts every gap in those numbers, per key; a number going back to 0 is a
restarted publisher (a new epoch), not a gap. The counts go into the ``platoon.recorder``
metadata and the ``--stats`` file.

Crash safety: the writer finishes its chunk and flushes the file at least every
:data:`platoon.tools.log.reader.FLUSH_INTERVAL_S`, so a SIGKILL loses at most that much;
a clean stop (end of run, SIGINT, SIGTERM) writes the summary and index.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import FrameType
from typing import IO, Any

import msgpack
import zenoh
from mcap.writer import CompressionType, Writer

from platoon.protocol.bus import Inbox
from platoon.protocol.constants import DEFAULT_FETCH_TIMEOUT_S, DISTRIBUTION
from platoon.protocol.discovery import fetch_scenario
from platoon.protocol.heap import freeze_startup_heap
from platoon.protocol.keys import RunKeys
from platoon.protocol.scenario import Scenario
from platoon.tools.log import writelock
from platoon.tools.log.reader import (
    ATTACHMENT_SCENARIO,
    FLUSH_INTERVAL_S,
    MESSAGE_ENCODING,
    METADATA_RECORDER,
    METADATA_RUN,
    PROFILE,
    dt_ns,
    liveliness_payload,
)

__all__ = ["RecorderStats", "record"]

log = logging.getLogger("platoon.record")

#: Wall seconds to keep recording after the world's token disappears.
TAIL_S = 0.5
#: Wall seconds between drains of the data channel.
POLL_S = 0.005
#: Samples the data channel holds before Zenoh's receive thread waits for the recorder.
DATA_CAPACITY = 1 << 16
_PACKAGES = (DISTRIBUTION, "eclipse-zenoh", "numpy", "cvxpy", "clarabel", "msgpack", "mcap")


@dataclass
class RecorderStats:
    """What the recorder saw, per key."""

    messages: Counter[str] = field(default_factory=Counter)
    gaps: Counter[str] = field(default_factory=Counter)
    epochs: Counter[str] = field(default_factory=Counter)
    undecodable: Counter[str] = field(default_factory=Counter)
    liveliness: list[dict[str, Any]] = field(default_factory=list)
    last_seq: dict[str, int] = field(default_factory=dict)

    def sequence(self, key: str, seq: int) -> None:
        last = self.last_seq.get(key)
        if last is None or seq <= last:
            # First message, or the publisher restarted (a new epoch): no gap to count.
            self.epochs[key] += 1
        elif seq > last + 1:
            self.gaps[key] += seq - last - 1
        self.last_seq[key] = seq

    def to_dict(self) -> dict[str, Any]:
        return {
            "messages": dict(sorted(self.messages.items())),
            "total_messages": sum(self.messages.values()),
            "gaps": dict(sorted(self.gaps.items())),
            "total_gaps": sum(self.gaps.values()),
            "publisher_epochs": dict(sorted(self.epochs.items())),
            "undecodable": dict(sorted(self.undecodable.items())),
            "liveliness": self.liveliness,
        }


def _versions() -> dict[str, str]:
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "unknown"
    return out


#: A chunk is finished once it holds this many bytes, or after FLUSH_INTERVAL_S, whichever
#: comes first. 128 KiB: a salvaged or damaged file loses at most that much beyond the
#: flush interval, whatever the run's pace (a 5 s run of case 2, about 0.9 MB, is seven
#: chunks however fast it ran), at the cost of an index entry per chunk.
CHUNK_BYTES = 1 << 17


class _Recorder:
    def __init__(self, stream: IO[bytes], run: str, scenario: Scenario, inbox: Inbox) -> None:
        self.run = run
        self.inbox = inbox

        self.keys = RunKeys(run)
        self.dt_ns = dt_ns(scenario.sim.dt)
        self.writer = Writer(stream, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library=f"platoon {_versions()[DISTRIBUTION]}")
        self.channels: dict[str, int] = {}
        self.stats = RecorderStats()
        self.last_log_time = 0
        self.sequence = 0
        run_meta = {
            "run": run,
            "scenario": scenario.name,
            "seed": scenario.sim.seed,
            # Overrides the world ran with are in effect here: the attachment is the file
            # as written, so a reader re-applies seed and noise_free (tools/log/session.py).
            "noise_free": scenario.sensors.is_noise_free,
            "dt": scenario.sim.dt,
            "robots": [r.id for r in scenario.robots],
            "versions": _versions(),
            "started_wall_ns": time.time_ns(),
        }
        self.writer.add_metadata(METADATA_RUN, {k: json.dumps(v) for k, v in run_meta.items()})
        self.writer.add_attachment(
            log_time=0,
            create_time=time.time_ns(),
            name=ATTACHMENT_SCENARIO,
            media_type="application/toml",
            data=scenario.text.encode("utf-8"),
        )

    def channel(self, topic: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            cid = self.writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=0
            )
            self.channels[topic] = cid
        return cid

    def write(self, topic: str, data: bytes, *, synthetic: bool = False) -> None:
        """Log one payload; ``synthetic`` marks the recorder's own liveliness records."""
        received = time.time_ns()
        log_time = self.last_log_time
        try:
            d = msgpack.unpackb(data, raw=False)
        except (ValueError, TypeError, msgpack.exceptions.UnpackException):
            d = None
        if isinstance(d, dict) and isinstance(d.get("k"), int) and not isinstance(d.get("k"), bool):
            k = d["k"]
            if 0 <= k < (1 << 62) // max(self.dt_ns, 1):
                log_time = k * self.dt_ns
            seq = d.get("seq")
            if isinstance(seq, int) and not isinstance(seq, bool):
                self.stats.sequence(topic, seq)
        elif not synthetic:
            self.stats.undecodable[topic] += 1
        self.last_log_time = max(self.last_log_time, log_time)
        self.writer.add_message(
            channel_id=self.channel(topic),
            log_time=log_time,
            publish_time=received,
            sequence=self.sequence,
            data=data,
        )
        self.sequence += 1
        self.stats.messages[topic] += 1

    def finish(self) -> None:
        self.writer.add_metadata(
            METADATA_RECORDER, {k: json.dumps(v) for k, v in self.stats.to_dict().items()}
        )
        self.writer.finish()


class _StopFlag:
    """Set by SIGINT/SIGTERM; the loop checks it at least every flush interval."""

    requested = False

    @classmethod
    def handler(cls, signum: int, frame: FrameType | None) -> None:
        cls.requested = True


def record(
    conf: zenoh.Config,
    run: str,
    out: Path,
    *,
    stats_path: Path | None = None,
    fetch_timeout_s: float = DEFAULT_FETCH_TIMEOUT_S,
    status: Any = lambda line: None,
) -> dict[str, Any]:
    """Record run ``run`` to ``out`` until the world leaves, or SIGINT/SIGTERM.

    Returns
    -------
    dict
        The recorder statistics (also written to ``stats_path`` and the file's metadata).
    """
    keys = RunKeys(run)
    _StopFlag.requested = False
    with zenoh.open(conf) as session:
        inbox = Inbox()
        data_sub = session.declare_subscriber(
            keys.everything, zenoh.handlers.FifoChannel(DATA_CAPACITY)
        )
        alive_sub = session.liveliness().declare_subscriber(
            f"{keys.root}/alive/**", inbox.sink("alive"), history=True
        )
        _, scenario = fetch_scenario(session, run, fetch_timeout_s)
        # Only from here do SIGINT and SIGTERM merely end the loop (so that the file is
        # finished). Before, there is no file to finish, and a flag would go unseen: a
        # recorder still connecting sits in zenoh.open, where no Python handler runs, so a
        # launcher stopping a failed run would wait out its grace period for nothing.
        previous = {s: signal.signal(s, _StopFlag.handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            with _named(out), out.open("wb") as stream:
                # Until the file is closed (or the process dies): `info` says "being written".
                writelock.hold(stream)
                rec = _Recorder(stream, run, scenario, inbox)
                token = session.liveliness().declare_token(keys.alive_recorder)
                freeze_startup_heap()
                status("ready")
                try:
                    _loop(rec, inbox, data_sub, keys, session)
                finally:
                    for entity in (token, alive_sub):
                        entity.undeclare()
                    # Everything already received is written before the summary (a
                    # channel cannot be read once its subscriber is undeclared).
                    _drain(rec, data_sub)
                    data_sub.undeclare()
                    while (got := inbox.get(0.0)) is not None:
                        _take(rec, keys, *got)
                    rec.finish()
            stats = rec.stats.to_dict()
            if stats_path is not None:
                with _named(stats_path):
                    stats_path.write_text(json.dumps(stats, indent=2) + "\n")
            status("finished")
            return stats
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


@contextlib.contextmanager
def _named(path: Path) -> Iterator[None]:
    """Give an OS error raised while writing ``path`` (a full disk) the file's name.

    The only other OS calls in the block print status lines: a closed stdout is not the
    file's fault.
    """
    try:
        yield
    except BrokenPipeError:
        raise
    except OSError as exc:
        exc.filename = exc.filename or str(path)
        raise


def _take(
    rec: _Recorder, keys: RunKeys, tag: str, item: Any, session: zenoh.Session | None = None
) -> bool:
    """Write one inbox item (a gains reply or a liveliness change); True if it was the
    world's token disappearing. Data samples come through the FIFO channel (_drain)."""
    if tag == "gains_reply":
        sample = item.ok
        if sample is not None and str(sample.key_expr) not in rec.channels:
            rec.write(str(sample.key_expr), sample.payload.to_bytes())
        return False
    topic = str(item.key_expr)
    alive = item.kind == zenoh.SampleKind.PUT
    rec.stats.liveliness.append({"key": topic, "alive": alive, "log_time": rec.last_log_time})
    rec.write(topic, liveliness_payload(rec.run, topic, alive), synthetic=True)

    agents = keys.alive_agents.removesuffix("*")
    if alive and session is not None and topic.startswith(agents):
        # An agent publishes its gains once, perhaps before this recorder subscribed:
        # ask its queryable, so the log always has them.
        robot = topic.removeprefix(agents)
        if keys.gains(robot) not in rec.channels:
            session.get(keys.gains(robot), rec.inbox.sink("gains_reply"), timeout=10.0)
    return topic == keys.alive_world and not alive


def _drain(rec: _Recorder, data_sub: Any) -> None:
    """Write every data sample already received."""
    while (sample := data_sub.try_recv()) is not None:
        rec.write(str(sample.key_expr), sample.payload.to_bytes())


def _loop(
    rec: _Recorder, inbox: Inbox, data_sub: Any, keys: RunKeys, session: zenoh.Session
) -> None:
    next_flush = time.monotonic() + FLUSH_INTERVAL_S
    world_gone_at: float | None = None
    while not _StopFlag.requested:
        now = time.monotonic()
        if world_gone_at is not None and now >= world_gone_at + TAIL_S:
            return
        wait = next_flush - now
        if world_gone_at is not None:
            wait = min(wait, world_gone_at + TAIL_S - now)
        got = inbox.get(max(0.0, min(wait, POLL_S)))
        _drain(rec, data_sub)
        if got is not None and _take(rec, keys, *got, session=session):
            world_gone_at = time.monotonic()
        if time.monotonic() >= next_flush:
            rec.writer.flush()
            next_flush = time.monotonic() + FLUSH_INTERVAL_S
    log.info("stopping on a signal")
