"""``platoon recover``: a clean, indexed MCAP file from a salvaged, truncated or damaged one.

Like ``mcap recover`` (the mcap CLI), the source is read from the start, record by record,
as far as it can be read, and everything readable is written to a new file through the
``mcap`` library's writer, which adds the chunk and message indexes, the statistics and
the summary. Unlike it, the result says what was lost.

What is read (:func:`recover`):

- the header (its profile and library are kept); schemas, channels, messages (inside
  chunks or not), metadata and attachments, in file order. Schema and channel ids are
  renumbered by the writer; topics, encodings, channel metadata, schema data, message
  times, sequence numbers and payloads are copied unchanged, and messages keep their
  file order;
- a chunk is kept whole or skipped whole: skipped if it cannot be decompressed, if its
  decompressed bytes fail the chunk's CRC (when the writer stored one), or if its records
  do not parse. The message indexes after a skipped chunk say how many messages of each
  channel it held; an attachment whose CRC fails, or a record that does not parse, is
  skipped too;
- reading stops at the data section's end record (``DataEnd``, or a footer), so a damaged
  or missing summary loses nothing; or at the first record that does not fit in the file
  (a truncated tail, or a damaged record length, which ends the read the same way).

What it reports (:class:`Recovery`): messages recovered per channel; whether the data
section was truncated and how many bytes after the last good record could not be read;
the skipped chunks and records. The number of messages lost is exact when the source's
summary is readable (its statistics count every message), or when the data section ended
properly (the lost ones are those of the skipped chunks' indexes); after a truncated tail
without a summary it is unknown (at least those of the skipped chunks). A partial chunk
at the cut is not decompressed: its messages are lost, as with ``mcap recover``.

The output is written to a temporary file next to ``OUT`` and renamed at the end, so a
failed recovery leaves no half-written file; the source is only read. The metadata record
``platoon.recover`` (JSON-encoded values, like ``platoon.run``) says what was recovered
from which file.
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Final

from platoon.protocol.errors import PlatoonError
from platoon.tools.log import writelock
from platoon.tools.log.reader import METADATA_RECOVER, LogError

__all__ = [
    "METADATA_RECOVER",
    "RecoverError",
    "Recovery",
    "SkippedChunk",
    "SkippedRecord",
    "recover",
]

#: The metadata record a recovered file carries.
#: The MCAP magic at the start (and end) of every file.
MAGIC: Final[bytes] = b"\x89MCAP0\r\n"
#: Opcode and length before every record.
_RECORD_HEAD: Final[struct.Struct] = struct.Struct("<BQ")
#: Chunk compressions the ``mcap`` library reads.
_COMPRESSIONS: Final[tuple[str, ...]] = ("", "zstd", "lz4")


class RecoverError(PlatoonError, ValueError):
    """The output cannot be written as asked (it is the input, or exists); says why."""


@dataclass(frozen=True, slots=True)
class SkippedChunk:
    """A chunk that was not copied.

    Attributes
    ----------
    offset : int
        Its byte offset in the source.
    reason : str
        Why: not decompressible, a CRC mismatch, malformed records.
    lost : dict or None
        Messages per topic, from the message indexes that follow it; None if it has none.
    """

    offset: int
    reason: str
    lost: dict[str, int] | None


@dataclass(frozen=True, slots=True)
class SkippedRecord:
    """A record outside the chunks (attachment, metadata, ...) that was not copied."""

    offset: int
    kind: str
    reason: str


@dataclass
class Recovery:
    """What :func:`recover` read, wrote and lost.

    Attributes
    ----------
    source, output : Path
        The files.
    source_bytes : int
        The source's size.
    read_bytes : int
        Bytes up to the end of the last record read (the data section's end record in a
        file that has one).
    data_end : bool
        The data section ended with its end record (or a footer): nothing was cut off.
    source_summary : bool
        The source's summary was readable (its statistics give exact losses).
    recovered : Counter
        Messages written per topic.
    expected : dict or None
        Messages per topic according to the source's statistics.
    known_lost : Counter
        Messages per topic known to be lost: in skipped chunks, or on a channel whose
        definition was lost.
    unknown_loss : bool
        A skipped chunk had no message index, so its messages cannot be counted.
    being_written : bool
        A recorder held the source's lock (:mod:`platoon.tools.log.writelock`): the
        output has what was written so far.
    """

    source: Path
    output: Path
    source_bytes: int
    read_bytes: int = 0
    data_end: bool = False
    source_summary: bool = False
    profile: str = ""
    recovered: Counter[str] = field(default_factory=Counter)
    expected: dict[str, int] | None = None
    known_lost: Counter[str] = field(default_factory=Counter)
    unknown_loss: bool = False
    being_written: bool = False
    chunks: int = 0
    schemas: int = 0
    channels: int = 0
    attachments: int = 0
    metadata: int = 0
    skipped_chunks: list[SkippedChunk] = field(default_factory=list)
    skipped_records: list[SkippedRecord] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def truncated(self) -> bool:
        """The data section has no end: the file was cut (or a record length is damaged)."""
        return not self.data_end

    @property
    def tail_bytes(self) -> int:
        """Bytes after the last good record that could not be read (0 if not truncated)."""
        return max(0, self.source_bytes - self.read_bytes) if self.truncated else 0

    @property
    def messages(self) -> int:
        """Messages written."""
        return sum(self.recovered.values())

    def lost_per_topic(self) -> dict[str, int | None]:
        """Messages lost per topic; None where the number is unknown (a truncated tail)."""
        topics = set(self.recovered) | set(self.known_lost) | set(self.expected or {})
        out: dict[str, int | None] = {}
        for topic in sorted(topics):
            if self.expected is not None:
                # The statistics count every message; never report a negative loss even if
                # a damaged file's statistics disagree with its data.
                out[topic] = max(0, self.expected.get(topic, 0) - self.recovered[topic])
            elif self.exact:
                out[topic] = self.known_lost[topic]
            else:
                out[topic] = None
        return out

    @property
    def exact(self) -> bool:
        """The number of messages lost is known."""
        return self.expected is not None or (self.data_end and not self.unknown_loss)

    @property
    def messages_lost(self) -> int | None:
        """Messages lost in all, or None if unknown."""
        if not self.exact:
            return None
        return sum(n or 0 for n in self.lost_per_topic().values())

    @property
    def messages_lost_at_least(self) -> int:
        """A lower bound of the messages lost (the exact number when it is known)."""
        lost = self.messages_lost
        return sum(self.known_lost.values()) if lost is None else lost

    @property
    def lost(self) -> bool:
        """Something of the source is not in the output."""
        return bool(
            self.truncated
            or self.skipped_chunks
            or self.skipped_records
            or self.notes
            or self.messages_lost != 0
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON data (``recover --json``)."""
        lost = self.lost_per_topic()
        return {
            "source": str(self.source),
            "output": str(self.output),
            "lost": self.lost,
            "source_bytes": self.source_bytes,
            "read_bytes": self.read_bytes,
            "truncated": self.truncated,
            "tail_bytes": self.tail_bytes,
            "source_summary": self.source_summary,
            "being_written": self.being_written,
            "messages": self.messages,
            "messages_lost": self.messages_lost,
            "messages_lost_at_least": self.messages_lost_at_least,
            "channels": [
                {
                    "topic": topic,
                    "recovered": self.recovered[topic],
                    "lost": lost[topic],
                    "lost_at_least": self.known_lost[topic] if lost[topic] is None else None,
                }
                for topic in sorted(lost)
            ],
            "chunks": self.chunks,
            "schemas": self.schemas,
            "channel_count": self.channels,
            "attachments": self.attachments,
            "metadata": self.metadata,
            "skipped_chunks": [
                {"offset": c.offset, "reason": c.reason, "lost": c.lost}
                for c in self.skipped_chunks
            ],
            "skipped_records": [
                {"offset": r.offset, "kind": r.kind, "reason": r.reason}
                for r in self.skipped_records
            ],
            "notes": list(self.notes),
        }


# --------------------------------------------------------------------------- output path


def check_output(source: Path, out: Path, *, force: bool) -> None:
    """Refuse an output that is the source itself, a directory, or exists (without force).

    Raises
    ------
    RecoverError
        Why the output cannot be written.
    """
    same = out.resolve() == source.resolve()
    try:
        same = same or (out.exists() and os.path.samefile(source, out))
    except OSError:
        pass  # the source is missing: reading it reports that
    if same:
        raise RecoverError(f"{out}: the output would overwrite the input")
    if out.is_dir():
        raise RecoverError(f"{out}: is a directory")
    if out.exists() and not force:
        raise RecoverError(f"{out}: exists (--force overwrites it)")
    above = out.parent
    while not above.exists() and above != above.parent:
        above = above.parent
    if not above.is_dir():
        raise RecoverError(f"{out}: {above} is not a directory")


# --------------------------------------------------------------------------- reading


class _Malformed(Exception):
    """A record whose bytes do not parse; ``args[0]`` says why."""


def _parse(cls: Any, body: bytes, *args: Any) -> Any:
    """Record class ``cls`` read from its body, or :class:`_Malformed`."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError

    try:
        return cls.read(ReadDataStream(io.BytesIO(body)), *args)
    except (McapError, struct.error, ValueError) as exc:
        raise _Malformed(f"malformed {cls.__name__.lower()}: {type(exc).__name__}") from None


def _chunk_records(chunk: Any) -> list[Any]:
    """The records inside ``chunk``, or :class:`_Malformed` with the reason it is skipped."""
    import zstandard
    from mcap.exceptions import McapError
    from mcap.stream_reader import CRCValidationError, breakup_chunk

    if chunk.compression not in _COMPRESSIONS:
        raise _Malformed(f"unknown compression {chunk.compression!r}")
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError:
        raise _Malformed("CRC mismatch") from None
    except (zstandard.ZstdError, RuntimeError) as exc:
        # lz4 reports a bad frame as a RuntimeError.
        raise _Malformed(f"cannot be decompressed: {exc}") from None
    except (McapError, struct.error, ValueError) as exc:
        raise _Malformed(f"malformed records: {type(exc).__name__}") from None


def _source_summary(path: Path) -> Any:
    """The source's summary (schemas, channels, statistics), or None if unreadable."""
    import zstandard
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    with path.open("rb") as stream:
        try:
            return make_reader(stream).get_summary()
        except (McapError, struct.error, ValueError, EOFError, OSError, zstandard.ZstdError):
            return None  # no footer or summary: a salvaged file


class _Copier:
    """Copies records from the source to a :class:`mcap.writer.Writer`, counting losses."""

    def __init__(self, writer: Any, result: Recovery, summary: Any) -> None:
        self.writer = writer
        self.result = result
        self.schemas: dict[int, int] = {}  # source schema id -> output id
        self.channels: dict[int, int] = {}  # source channel id -> output id
        self.topics: dict[int, str] = {}  # source channel id -> topic
        self.summary_schemas: dict[int, Any] = dict(summary.schemas) if summary else {}
        self.summary_channels: dict[int, Any] = dict(summary.channels) if summary else {}
        for cid, ch in self.summary_channels.items():
            self.topics[cid] = ch.topic
        stats = summary.statistics if summary else None
        if stats is not None:
            expected: Counter[str] = Counter()
            for cid, n in stats.channel_message_counts.items():
                expected[self.topic(cid)] += n
            result.expected = dict(expected)

    def topic(self, cid: int) -> str:
        return self.topics.get(cid, f"<channel {cid}>")

    def schema(self, record: Any) -> None:
        if record.id in self.schemas or record.id == 0:
            return
        self.schemas[record.id] = self.writer.register_schema(
            name=record.name, encoding=record.encoding, data=record.data
        )
        self.result.schemas += 1

    def channel(self, record: Any) -> None:
        if record.id in self.channels:
            return
        schema_id = 0
        if record.schema_id != 0:
            if record.schema_id not in self.schemas and record.schema_id in self.summary_schemas:
                self.schema(self.summary_schemas[record.schema_id])
            if record.schema_id in self.schemas:
                schema_id = self.schemas[record.schema_id]
            else:
                self.result.notes.append(
                    f"channel {record.topic!r}: its schema {record.schema_id} is lost; "
                    "written without a schema"
                )
        self.channels[record.id] = self.writer.register_channel(
            topic=record.topic,
            message_encoding=record.message_encoding,
            schema_id=schema_id,
            metadata=dict(record.metadata),
        )
        self.topics[record.id] = record.topic
        self.result.channels += 1

    def message(self, record: Any) -> None:
        cid = record.channel_id
        if cid not in self.channels and cid in self.summary_channels:
            # Its channel record was in a lost chunk; the summary still has it.
            self.channel(self.summary_channels[cid])
        if cid not in self.channels:
            self.result.known_lost[self.topic(cid)] += 1
            return
        self.writer.add_message(
            channel_id=self.channels[cid],
            log_time=record.log_time,
            publish_time=record.publish_time,
            sequence=record.sequence,
            data=record.data,
        )
        self.result.recovered[self.topic(cid)] += 1

    def inner(self, record: Any) -> None:
        """One record of a chunk, or of an unchunked data section."""
        from mcap.records import Channel, Message, Schema

        if isinstance(record, Schema):
            self.schema(record)
        elif isinstance(record, Channel):
            self.channel(record)
        elif isinstance(record, Message):
            self.message(record)


def _read_records(stream: BinaryIO, copier: _Copier, result: Recovery, data_crc: int) -> None:
    """Copy every readable record of the data section after the header to ``copier``.

    ``data_crc`` is the CRC-32 of the bytes before (magic and header), continued over every
    record up to the data section's end record, whose stored CRC (if any) it is checked
    against.
    """
    from mcap.opcode import Opcode
    from mcap.records import (
        Attachment,
        Channel,
        Chunk,
        DataEnd,
        Message,
        MessageIndex,
        Metadata,
        Schema,
    )

    size = result.source_bytes
    pos = stream.tell()
    pending: SkippedChunk | None = None  # the skipped chunk whose message indexes follow
    pending_lost: Counter[str] = Counter()

    def settle() -> None:
        nonlocal pending
        if pending is None:
            return
        lost = dict(pending_lost) if pending_lost else None
        result.skipped_chunks.append(SkippedChunk(pending.offset, pending.reason, lost))
        if lost is None:
            result.unknown_loss = True
        else:
            result.known_lost.update(pending_lost)
        pending = None
        pending_lost.clear()

    while True:
        head = stream.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            break  # the end of the file, without the data section's end: truncated
        opcode, length = _RECORD_HEAD.unpack(head)
        if length > size - pos - _RECORD_HEAD.size:
            break  # cut short (or a damaged length, which ends the read the same way)
        body = stream.read(length)
        if len(body) < length:
            break  # the file shrank while being read
        offset, pos = pos, pos + _RECORD_HEAD.size + length
        if opcode != Opcode.MESSAGE_INDEX:
            settle()
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            result.data_end = True
            if opcode == Opcode.DATA_END:
                try:
                    stored = _parse(DataEnd, body).data_section_crc
                except _Malformed:
                    stored = 0
                if stored not in (0, data_crc):
                    result.notes.append(
                        "the data section's CRC does not match: a record outside the "
                        "chunks may be damaged"
                    )
            result.read_bytes = pos
            return
        data_crc = zlib.crc32(body, zlib.crc32(head, data_crc))
        result.read_bytes = pos
        try:
            if opcode == Opcode.CHUNK:
                chunk = _parse(Chunk, body)
                try:
                    records = _chunk_records(chunk)
                except _Malformed as exc:
                    pending = SkippedChunk(offset, str(exc.args[0]), None)
                    continue
                for record in records:
                    copier.inner(record)
                result.chunks += 1
            elif opcode == Opcode.MESSAGE_INDEX:
                if pending is not None:
                    index = _parse(MessageIndex, body)
                    pending_lost[copier.topic(index.channel_id)] += len(index.records)
            elif opcode == Opcode.SCHEMA:
                copier.inner(_parse(Schema, body))
            elif opcode == Opcode.CHANNEL:
                copier.inner(_parse(Channel, body))
            elif opcode == Opcode.MESSAGE:
                if length < 22:  # channel id, sequence and two times come first
                    raise _Malformed("malformed message: too short")
                copier.inner(_parse(Message, body, length))
            elif opcode == Opcode.METADATA:
                meta = _parse(Metadata, body)
                copier.writer.add_metadata(meta.name, dict(meta.metadata))
                result.metadata += 1
            elif opcode == Opcode.ATTACHMENT:
                att = _parse(Attachment, body)
                stored = int.from_bytes(body[-4:], "little")
                if stored != 0 and stored != zlib.crc32(body[:-4]):
                    raise _Malformed(f"attachment {att.name!r}: CRC mismatch")
                copier.writer.add_attachment(
                    create_time=att.create_time,
                    log_time=att.log_time,
                    name=att.name,
                    media_type=att.media_type,
                    data=att.data,
                )
                result.attachments += 1
            # Indexes, statistics and unknown records of the data section: the writer
            # makes its own indexes; unknown opcodes are skipped, as the spec allows.
        except _Malformed as exc:
            try:
                kind = Opcode(opcode).name.lower()
            except ValueError:
                kind = f"opcode {opcode}"
            result.skipped_records.append(SkippedRecord(offset, kind, str(exc.args[0])))
    settle()


def recover(source: Path, out: Path, *, force: bool = False) -> Recovery:
    """Write everything readable of MCAP file ``source`` to a clean, indexed ``out``.

    Raises
    ------
    LogError
        ``source`` is missing, not an MCAP file, or has not even a whole header.
    RecoverError
        ``out`` is ``source`` itself, a directory, or exists (without ``force``).
    OSError
        ``out`` cannot be written.
    """
    from mcap.records import Header
    from mcap.writer import CompressionType, Writer

    source, out = Path(source), Path(out)
    check_output(source, out, force=force)
    try:
        size = source.stat().st_size
        stream = source.open("rb")
    except OSError as exc:
        raise LogError(f"{source}: {exc.strerror or exc}") from None
    result = Recovery(source=source, output=out, source_bytes=size)
    result.being_written = writelock.held(source) is True
    with stream:
        if stream.read(len(MAGIC)) != MAGIC:
            raise LogError(f"{source}: not an MCAP file (no MCAP magic at the start)")
        head = stream.read(_RECORD_HEAD.size)
        opcode, length = _RECORD_HEAD.unpack(head) if len(head) == _RECORD_HEAD.size else (0, 0)
        body = stream.read(length) if opcode == 1 and length <= size else b""
        if opcode != 1 or len(body) < length:
            raise LogError(f"{source}: not a readable MCAP file (no whole header record)")
        try:
            header = _parse(Header, body)
        except _Malformed as exc:
            raise LogError(f"{source}: {exc.args[0]}") from None
        result.profile = header.profile
        data_crc = zlib.crc32(body, zlib.crc32(head, zlib.crc32(MAGIC)))
        summary = _source_summary(source)
        result.source_summary = summary is not None
        out.parent.mkdir(parents=True, exist_ok=True)
        # Written next to OUT and renamed at the end; a name of its own, never the source's.
        part = out.with_name(f".{out.name}.{os.getpid()}.part")
        if part.resolve() == source.resolve():
            raise RecoverError(f"{out}: its temporary file {part} would be the input")
        try:
            with part.open("wb") as sink:
                writer = Writer(sink, chunk_size=1 << 20, compression=CompressionType.ZSTD)
                writer.start(profile=header.profile, library=header.library)
                copier = _Copier(writer, result, summary)
                _read_records(stream, copier, result, data_crc)
                writer.add_metadata(METADATA_RECOVER, _provenance(result))
                writer.finish()
            os.replace(part, out)
        finally:
            part.unlink(missing_ok=True)
    return result


def _provenance(result: Recovery) -> dict[str, str]:
    """The ``platoon.recover`` metadata: the source and what it lost, JSON-encoded."""
    data = {
        "source": str(result.source),
        "source_bytes": result.source_bytes,
        "read_bytes": result.read_bytes,
        "truncated": result.truncated,
        "tail_bytes": result.tail_bytes,
        "messages": result.messages,
        "messages_lost": result.messages_lost,
        "messages_lost_at_least": result.messages_lost_at_least,
        "skipped_chunks": len(result.skipped_chunks),
        "skipped_records": len(result.skipped_records),
    }
    return {k: json.dumps(v) for k, v in data.items()}
