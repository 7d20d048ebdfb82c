"""The MCAP session log: its layout, and a reader that salvages unfinished files.

Layout of a file written by ``platoon record`` (docs/recording.md):

- profile ``platoon``; one channel per bus key (its topic is the key), with
  ``message_encoding = "msgpack"`` and no schema: each message's data is the payload
  exactly as it crossed the bus;
- liveliness changes on channels ``<key>`` of the liveliness tokens, with a payload made by
  the recorder (:func:`liveliness_payload`);
- log time = the message's sim time ``k·dt`` in integer nanoseconds; publish time = the
  wall time (ns since the Unix epoch) the recorder received it;
- metadata ``platoon.run`` (run id, scenario name, seed, dt, package versions) and, after a
  clean stop, ``platoon.recorder`` (per-key counts and sequence gaps);
- an attachment ``scenario.toml`` with the scenario text as the world served it.

A recorder killed with SIGKILL leaves a file without summary or footer. The recorder
finishes a chunk at least every :data:`FLUSH_INTERVAL_S`, so :func:`open_log` salvages
everything but the last interval of data.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from platoon.protocol.errors import PlatoonError
from platoon.protocol.wire import LivelinessRecord, encode

__all__ = [
    "FLUSH_INTERVAL_S",
    "LogError",
    "LogFile",
    "LoggedMessage",
    "dt_ns",
    "liveliness_payload",
    "open_log",
]

PROFILE: Final[str] = "platoon"
MESSAGE_ENCODING: Final[str] = "msgpack"
METADATA_RUN: Final[str] = "platoon.run"
METADATA_RECORDER: Final[str] = "platoon.recorder"
#: What ``platoon recover`` read and lost, in the clean copy it writes.
METADATA_RECOVER: Final[str] = "platoon.recover"
ATTACHMENT_SCENARIO: Final[str] = "scenario.toml"
#: Longest wall time between two finished chunks: the most a SIGKILL can lose.
FLUSH_INTERVAL_S: Final[float] = 0.5


#: What reading a cut or corrupt MCAP file raises: a record cut short (EndOfFile is an
#: McapError; struct.error inside a record), a broken ZSTD chunk, or garbage lengths.
_TRUNCATION_ERRORS = (
    McapError,
    ValueError,
    EOFError,
    OSError,
    KeyError,
    struct.error,
    zstandard.ZstdError,
)


class LogError(PlatoonError, ValueError):
    """A file that is not a readable platoon MCAP log; the message says why."""


def dt_ns(dt: float) -> int:
    """The tick length in integer nanoseconds (log time of tick ``k`` is ``k * dt_ns``)."""
    return round(dt * 1e9)


def liveliness_payload(run: str, key: str, alive: bool) -> bytes:
    """The recorder's msgpack record of a liveliness token appearing or disappearing."""
    return encode(LivelinessRecord(run=run, key=key, alive=alive))


@dataclass(frozen=True, slots=True)
class LoggedMessage:
    """One message of a log."""

    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class LogFile:
    """What :func:`open_log` read.

    Attributes
    ----------
    path : Path
        The file.
    complete : bool
        True if the file has its summary and footer (the recorder finished it).
    salvaged_bytes, file_bytes : int
        Bytes read up to the last complete record, and the file's size; their difference
        was lost (an unfinished chunk) in a salvaged file.
    metadata : dict
        Metadata records by name.
    attachments : dict
        Attachment data by name.
    messages : list of LoggedMessage
        Every message, in file order (log-time order within each channel).
    """

    path: Path
    complete: bool
    salvaged_bytes: int
    file_bytes: int
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    messages: list[LoggedMessage] = field(default_factory=list)

    @property
    def lost_data(self) -> bool:
        """Part of the run may be missing: the file is unfinished, or it is the copy
        ``platoon recover`` made of a file that lost messages (or may have)."""
        if not self.complete:
            return True
        meta = self.metadata.get(METADATA_RECOVER)
        if meta is None:
            return False
        got = {k: json.loads(v) for k, v in meta.items()}
        lost = got.get("messages_lost")
        skipped = got.get("skipped_chunks", 0) or got.get("skipped_records", 0)
        return bool(got.get("truncated")) or lost is None or lost > 0 or bool(skipped)

    @property
    def run(self) -> dict[str, Any]:
        """The ``platoon.run`` metadata, with JSON fields decoded."""
        meta = self.metadata.get(METADATA_RUN)
        if meta is None:
            raise LogError(f"{self.path}: no {METADATA_RUN} metadata; not a platoon log")
        return {k: json.loads(v) for k, v in meta.items()}

    @property
    def recorder(self) -> dict[str, Any] | None:
        """The ``platoon.recorder`` statistics, or None in a salvaged file."""
        meta = self.metadata.get(METADATA_RECORDER)
        return None if meta is None else {k: json.loads(v) for k, v in meta.items()}

    @property
    def scenario_text(self) -> str:
        """The scenario the run used."""
        data = self.attachments.get(ATTACHMENT_SCENARIO)
        if data is None:
            raise LogError(f"{self.path}: no {ATTACHMENT_SCENARIO} attachment")
        return data.decode("utf-8")

    def topics(self) -> list[str]:
        """Every channel topic, sorted."""
        return sorted({m.topic for m in self.messages})

    def on(self, topic: str) -> Iterator[LoggedMessage]:
        """The messages of one channel, in order."""
        return (m for m in self.messages if m.topic == topic)


def open_log(path: Path) -> LogFile:
    """Read a platoon MCAP log, salvaging it if the recorder did not finish it.

    Raises
    ------
    LogError
        The file is missing, not MCAP, or has no readable records at all.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with path.open("rb") as stream:
            try:
                reader = make_reader(stream)
                summary = reader.get_summary()
            except _TRUNCATION_ERRORS:
                summary = None
            if summary is not None and summary.statistics is not None:
                stream.seek(0)
                return _read_stream(path, stream, size, complete=True)
            stream.seek(0)
            return _read_stream(path, stream, size, complete=False)
    except OSError as exc:
        raise LogError(f"{path}: {exc.strerror or exc}") from None


def _read_stream(path: Path, stream: Any, size: int, *, complete: bool) -> LogFile:
    from mcap.records import Attachment, Channel, Footer, Message, Metadata

    log = LogFile(path=path, complete=False, salvaged_bytes=0, file_bytes=size)
    channels: dict[int, str] = {}
    reader = StreamReader(stream, skip_magic=False, emit_chunks=False)
    seen_footer = False
    try:
        for record in reader.records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                log.messages.append(
                    LoggedMessage(
                        topic=channels.get(record.channel_id, f"<channel {record.channel_id}>"),
                        log_time=record.log_time,
                        publish_time=record.publish_time,
                        sequence=record.sequence,
                        data=record.data,
                    )
                )
            elif isinstance(record, Metadata):
                log.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Attachment):
                log.attachments[record.name] = record.data
            elif isinstance(record, Footer):
                seen_footer = True
            log.salvaged_bytes = stream.tell()
    except _TRUNCATION_ERRORS as exc:
        # A truncated tail (unfinished chunk, half-written record): keep what was read.
        if complete:
            raise LogError(f"{path}: corrupt MCAP file: {exc}") from None
    if not log.messages and not log.metadata:
        raise LogError(f"{path}: not a readable MCAP log (no records)")
    log.complete = complete and seen_footer
    if log.complete:
        log.salvaged_bytes = size
    return log
