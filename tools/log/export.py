"""``platoon export``: a session log as CSV files, or as a JSON MCAP file for Foxglove.

The source is a log written by ``platoon record`` (layout: :mod:`platoon.tools.log.reader`); an
unfinished one (recorder killed) is salvaged by :func:`platoon.tools.log.reader.open_log`.

- ``--format csv`` writes a directory with one CSV file per channel, named after the key
  without ``platoon/<run>/`` (slashes → ``__``: ``state__f1.csv``, ``agent__f1__gains.csv``),
  and ``undecodable.csv`` for the payloads that do not decode.
- ``--format json`` writes an MCAP file with every message as JSON (``message_encoding
  "json"``) under a JSON Schema per message type (:func:`json_schema`), the metadata and
  attachments of the source, and the robots' poses for Foxglove's 3-D panel:
  ``/platoon/poses`` (``foxglove.PosesInFrame``) and ``/platoon/scene``
  (``foxglove.SceneUpdate``), protobuf-encoded with the official Foxglove schemas.

A payload decodes if the validating decoder of its key accepts it
(:func:`platoon.protocol.wire.decode`, the recorder's liveliness records included). The
fields, their order, their CSV columns and their JSON Schema all come from the one
declaration of each message type (:func:`platoon.protocol.wire.message_fields`).
docs/recording.md ("Export") is the user's page.
"""

from __future__ import annotations

import csv
import json
import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

import msgpack

from platoon.protocol import keys, wire
from platoon.protocol.constants import DISTRIBUTION
from platoon.protocol.errors import PlatoonError
from platoon.protocol.fields import HEADER, INT_MAX, FieldSpec
from platoon.protocol.keys import PREFIX, Route
from platoon.tools.log.reader import LogError, LogFile, LoggedMessage, open_log

__all__ = [
    "MESSAGE_FIELDS",
    "ExportError",
    "ExportResult",
    "Source",
    "csv_columns",
    "export_csv",
    "export_json",
    "json_schema",
    "markdown_table",
]

#: Topics of the channels ``--format json`` adds.
POSES_TOPIC: Final[str] = "/platoon/poses"
SCENE_TOPIC: Final[str] = "/platoon/scene"
UNDECODABLE_TOPIC: Final[str] = "/platoon/undecodable"
#: The frame every pose is given in.
FRAME_ID: Final[str] = "world"
#: Columns that start every per-channel CSV file.
TIME_COLUMNS: Final[tuple[str, ...]] = ("log_time_ns", "publish_time_ns", "sim_time_s")
UNDECODABLE_COLUMNS: Final[tuple[str, ...]] = (
    "topic",
    "log_time_ns",
    "publish_time_ns",
    "reason",
    "data_hex",
)
UNDECODABLE_CSV: Final[str] = "undecodable.csv"
METADATA_EXPORT: Final[str] = "platoon.export"
JSON_SCHEMA_DIALECT: Final[str] = "https://json-schema.org/draft/2020-12/schema"


class ExportError(PlatoonError, ValueError):
    """The export cannot be written as asked (e.g. its output exists); the message says why."""


# --------------------------------------------------------------------------- field table

#: Every record type of a log and its fields in wire order (header first), from the one
#: declaration of each message (:mod:`platoon.protocol.wire`).
MESSAGE_FIELDS: Final[dict[str, tuple[FieldSpec, ...]]] = {
    kind: wire.message_fields(cls) for kind, cls in wire.RECORD_TYPES.items()
}


def csv_columns(kind: str) -> list[str]:
    """The header row of a CSV file of message type ``kind``."""
    cols = list(TIME_COLUMNS)
    for f in MESSAGE_FIELDS[kind]:
        if f.kind == "vec":
            cols += [f"{f.name}_{p}" for p in f.wire.parts]
        elif f.kind == "matrix":
            rows, n = f.wire.shape
            cols += [f"{f.name}_{i}_{j}" for i in range(rows) for j in range(n)]
        else:
            cols.append(f.name)
    return cols


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return v  # str, int, float (csv writes repr(float), which reads back bit for bit)


def _csv_row(kind: str, msg: LoggedMessage, d: dict[str, Any], dt: float) -> list[Any]:
    k = d.get("k")
    sim_time = k * dt if isinstance(k, int) else msg.log_time / 1e9
    row: list[Any] = [msg.log_time, msg.publish_time, sim_time]
    for f in MESSAGE_FIELDS[kind]:
        v = d.get(f.name, f.default)
        if f.kind == "vec":
            row += [""] * len(f.wire.parts) if v is None else v
        elif f.kind == "matrix":
            row += [x for r in v for x in r]
        elif f.kind == "json-map":
            row.append(json.dumps(v, ensure_ascii=False, allow_nan=False, separators=(",", ":")))
        else:
            row.append(_cell(v))
    return row


# --------------------------------------------------------------------------- JSON Schema


def _number_schema() -> dict[str, Any]:
    # JSON has no NaN or infinity: every JSON number is finite, as the decoders require.
    return {"type": "number"}


def _json_value_defs() -> dict[str, Any]:
    """``cert1`` … ``cert9``: JSON data nested at most :data:`wire.MAX_JSON_DEPTH` below the map."""
    defs: dict[str, Any] = {f"cert{wire.MAX_JSON_DEPTH + 1}": False}
    for depth in range(wire.MAX_JSON_DEPTH, 0, -1):
        child = {"$ref": f"#/$defs/cert{depth + 1}"}
        defs[f"cert{depth}"] = {
            "anyOf": [
                {"type": ["null", "boolean", "string", "number"]},
                {"type": "array", "items": child},
                {"type": "object", "additionalProperties": child},
            ]
        }
    return dict(sorted(defs.items(), key=lambda kv: int(kv[0][4:])))


def _field_schema(f: FieldSpec, kind: str, run: str) -> dict[str, Any]:
    w = f.wire
    s: dict[str, Any]
    if w.kind == "const":
        value = {"schema": wire.WIRE_SCHEMA, "type": kind, "run": run}[f.name]
        s = {"type": "integer" if isinstance(value, int) else "string", "const": value}
    elif w.kind == "int":
        if w.choices:
            s = {"type": "integer", "enum": list(w.choices)}
        else:
            top = INT_MAX if w.maximum is None else w.maximum
            s = {"type": "integer", "minimum": w.minimum, "maximum": top}
    elif w.kind == "number":
        s = _number_schema()
    elif w.kind == "str":
        s = {"type": "string", "maxLength": w.limit or wire.DEFAULT_STR_CHARS}
        if w.choices:
            s["enum"] = list(w.choices)
    elif w.kind == "bool":
        s = {"type": "boolean"}
    elif w.kind == "vec":
        n = len(w.parts)
        s = {"type": "array", "items": _number_schema(), "minItems": n, "maxItems": n}
    elif w.kind == "matrix":
        rows, cols = w.shape
        row = {"type": "array", "items": _number_schema(), "minItems": cols, "maxItems": cols}
        s = {"type": "array", "items": row, "minItems": rows, "maxItems": rows}
    elif w.kind == "json-map":
        s = {"type": "object", "additionalProperties": {"$ref": "#/$defs/cert1"}}
    else:  # pragma: no cover - Wire validates its kind
        raise AssertionError(w.kind)
    if f.nullable:
        s = {"anyOf": [s, {"type": "null"}]}
    if w.doc:
        s = {"description": w.doc, **s}
    return s


def json_schema(kind: str, run: str) -> dict[str, Any]:
    """The JSON Schema of message type ``kind`` of run ``run``.

    It accepts exactly the JSON form of the payloads that the decoder accepts, except for
    what JSON cannot tell or a per-type schema cannot know: ``3.0`` and ``3`` are one JSON
    number (the decoders refuse floats for integers), the robot id must also equal the
    key's robot, and a payload must fit in ``MAX_PAYLOAD_BYTES`` of msgpack.
    """
    fields = MESSAGE_FIELDS[kind]
    schema: dict[str, Any] = {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": f"platoon.{kind}",
        "description": f"platoon wire schema {wire.WIRE_SCHEMA} '{kind}' message "
        "(docs/protocol.md), exported from msgpack to JSON",
        "type": "object",
        "properties": {f.name: _field_schema(f, kind, run) for f in fields},
        "required": [f.name for f in fields if not f.wire.optional],
        "additionalProperties": False,
    }
    rules = [
        {
            "if": {"properties": {field: {"const": value}}, "required": [field]},
            "then": {"properties": {needed: {"not": {"type": "null"}}}},
        }
        for field, value, needed in getattr(wire.RECORD_TYPES[kind], "NEEDS", ())
    ]
    if rules:
        schema["allOf"] = rules
    if any(f.kind == "json-map" for f in fields):
        schema["$defs"] = _json_value_defs()
    return schema


# --------------------------------------------------------------------------- docs tables


def _doc_type(f: FieldSpec) -> str:
    """The type column of docs/protocol.md for one field."""
    w = f.wire
    if w.kind == "const":
        text = "int" if f.name == "schema" else "str"
    elif w.kind == "int":
        text = "int" if w.minimum >= 0 else f"int ≥ {w.minimum}".replace("-", "−")
    elif w.kind == "number":
        text = "float"
    elif w.kind == "str":
        text = f"str ≤ {w.limit or wire.DEFAULT_STR_CHARS}"
    elif w.kind == "bool":
        text = "bool"
    elif w.kind == "vec":
        text = "[" + ", ".join("float" for _ in w.parts) + "]"
    elif w.kind == "matrix":
        text = f"{w.shape[0]}×{w.shape[1]} floats"
    else:
        text = "map"
    if f.nullable:
        text += " or nil"
    if w.optional:
        text += ", optional"
    return text


def markdown_table(kind: str) -> str:
    """The field table of record type ``kind`` (``"header"``: the header) for docs/protocol.md.

    docs/protocol.md holds each between ``<!-- fields: KIND -->`` and ``<!-- /fields -->``;
    ``tests/test_protocol_doc.py`` fails when the page and the declarations differ.
    """
    specs = HEADER if kind == "header" else wire.message_fields(wire.RECORD_TYPES[kind])
    if kind != "header":
        specs = specs[len(HEADER) :] if "seq" in {f.name for f in specs} else specs[3:]
    rows = ["| field | type | unit | meaning |", "|---|---|---|---|"]
    for f in specs:
        cells = (f"`{f.name}`", _doc_type(f), f.wire.unit, f.wire.doc)
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


UNDECODABLE_SCHEMA: Final[dict[str, Any]] = {
    "$schema": JSON_SCHEMA_DIALECT,
    "title": "platoon.undecodable",
    "description": "a payload of the source log that does not decode, as hex",
    "type": "object",
    "properties": {
        "topic": {"type": "string", "description": "the source channel"},
        "reason": {"type": "string", "description": "why it does not decode"},
        "data_hex": {"type": "string", "pattern": "^([0-9a-f]{2})*$"},
    },
    "required": ["topic", "reason", "data_hex"],
    "additionalProperties": False,
}


# --------------------------------------------------------------------------- decoding


class _Undecodable(Exception):
    """A payload that does not decode; ``args[0]`` is why."""


def _unpack(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True)
    except (ValueError, TypeError, msgpack.exceptions.UnpackException) as exc:
        raise _Undecodable(f"not msgpack: {type(exc).__name__}: {exc}") from None


def _decode(route: Route | None, msg: LoggedMessage, run: str) -> dict[str, Any]:
    """The payload's msgpack map if its key's decoder accepts it, else :class:`_Undecodable`."""
    if route is None:
        raise _Undecodable(f"not a message key of run {run!r}")
    try:
        record = wire.decode(wire.RECORD_TYPES[route.type], msg.data, run=run, robot=route.robot)
    except wire.ProtocolError as exc:
        raise _Undecodable(str(exc)) from None
    if isinstance(record, wire.LivelinessRecord) and record.key != msg.topic:
        raise _Undecodable(f"key {record.key!r} on channel {msg.topic!r}")
    return _unpack(msg.data)


@dataclass
class Source:
    """A log opened for export (:meth:`open`): its messages, run id, dt and robots."""

    log: LogFile
    run: str
    dt: float
    robots: list[str]

    @classmethod
    def open(cls, path: Path) -> Source:
        try:
            log = open_log(path)
        except LogError:
            raise
        except Exception as exc:
            # open_log lets some errors of damaged files through (struct.error of a record
            # cut short, zstd errors of a corrupt chunk): the user gets one line all the same.
            why = "a record is cut short" if isinstance(exc, struct.error) else exc
            raise LogError(f"{path}: corrupt MCAP file: {why}") from None
        meta = log.run
        run, dt = meta.get("run"), meta.get("dt")
        if not isinstance(run, str) or isinstance(dt, bool) or not isinstance(dt, (int, float)):
            raise LogError(f"{path}: platoon.run metadata has no run id or dt")
        robots = meta.get("robots")
        if not isinstance(robots, list) or not all(isinstance(r, str) for r in robots):
            # Not in the metadata: the robots of the state keys, sorted.
            found = (keys.route(t, run) for t in log.topics())
            robots = sorted({r.robot for r in found if r and r.type == "state" and r.robot})
        return cls(log=log, run=run, dt=float(dt), robots=robots)

    def decoded(self) -> Iterator[tuple[LoggedMessage, Route | None, dict[str, Any] | str]]:
        """Every message with its route and its map, or the reason it does not decode."""
        routes: dict[str, Route | None] = {}
        for msg in self.log.messages:
            if msg.topic not in routes:
                routes[msg.topic] = keys.route(msg.topic, self.run)
            route = routes[msg.topic]
            yield msg, route, self.decode(msg, route)

    def decode(self, msg: LoggedMessage, route: Route | None) -> dict[str, Any] | str:
        """The map of one message of key route ``route``, or the reason it does not decode
        (also used by ``platoon cat``)."""
        try:
            return _decode(route, msg, self.run)
        except _Undecodable as exc:
            return str(exc.args[0])


@dataclass
class ExportResult:
    """What an export wrote."""

    output: Path
    files: list[Path] = field(default_factory=list)
    messages: int = 0
    undecodable: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    channels: int = 0
    pose_ticks: int = 0
    incomplete_ticks: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON data: the paths as strings."""
        return {
            "output": str(self.output),
            "files": [str(f) for f in self.files],
            "messages": self.messages,
            "undecodable": self.undecodable,
            "per_topic": self.per_topic,
            "channels": self.channels,
            "pose_ticks": self.pose_ticks,
            "incomplete_ticks": self.incomplete_ticks,
        }


# --------------------------------------------------------------------------- output paths


def default_output(path: Path, fmt: str) -> Path:
    """``session.mcap`` → ``session-csv`` (a directory) or ``session-json.mcap``."""
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(f"{stem}-csv" if fmt == "csv" else f"{stem}-json.mcap")


def _csv_name(topic: str, run: str) -> str:
    prefix = f"{PREFIX}/{run}/"
    return topic[len(prefix) :].replace("/", "__") if topic.startswith(prefix) else topic


def check_output(src: Path, out: Path, fmt: str, force: bool) -> None:
    try:
        if out.exists() and src.exists() and os.path.samefile(src, out):
            raise ExportError(f"{out}: the output would overwrite the input")
    except OSError:
        pass
    above = out.parent
    while not above.exists() and above != above.parent:
        above = above.parent
    if not above.is_dir():
        raise ExportError(f"{out}: {above} is not a directory")
    if fmt == "csv":
        if out.exists() and not out.is_dir():
            raise ExportError(f"{out}: exists and is not a directory")
        if out.is_dir() and any(out.iterdir()) and not force:
            raise ExportError(f"{out}: directory is not empty (--force replaces its CSV files)")
    else:
        if out.is_dir():
            raise ExportError(f"{out}: is a directory")
        if out.exists() and not force:
            raise ExportError(f"{out}: exists (--force overwrites it)")


# --------------------------------------------------------------------------- CSV


def export_csv(src: Source, out: Path, *, force: bool = False) -> ExportResult:
    """Write one CSV file per channel, and ``undecodable.csv``, into directory ``out``."""
    check_output(src.log.path, out, "csv", force)
    out.mkdir(parents=True, exist_ok=True)
    if force:
        for stale in out.glob("*.csv"):
            stale.unlink()
    result = ExportResult(output=out)
    streams: list[IO[str]] = []
    writers: dict[str, Any] = {}
    used = {UNDECODABLE_CSV}

    def open_csv(name: str, header: list[str]) -> Any:
        path = out / name
        stream = path.open("w", newline="", encoding="utf-8")
        streams.append(stream)
        result.files.append(path)
        w = csv.writer(stream, lineterminator="\n")
        w.writerow(header)
        return w

    try:
        bad = open_csv(UNDECODABLE_CSV, list(UNDECODABLE_COLUMNS))
        for msg, route, d in src.decoded():
            result.messages += 1
            if isinstance(d, str):
                result.undecodable += 1
                bad.writerow([msg.topic, msg.log_time, msg.publish_time, d, msg.data.hex()])
                continue
            assert route is not None
            w = writers.get(msg.topic)
            if w is None:
                base = name = _csv_name(msg.topic, src.run)
                n = 1
                while f"{name}.csv" in used:  # two keys that differ only by "/" and "__"
                    n += 1
                    name = f"{base}~{n}"
                used.add(f"{name}.csv")
                w = writers[msg.topic] = open_csv(f"{name}.csv", csv_columns(route.type))
            result.per_topic[msg.topic] = result.per_topic.get(msg.topic, 0) + 1
            w.writerow(_csv_row(route.type, msg, d, src.dt))
    finally:
        for stream in streams:
            stream.close()
    result.channels = len(result.per_topic)
    return result


# --------------------------------------------------------------------------- JSON MCAP


def file_descriptor_set(message_class: Any) -> bytes:
    """The serialized ``FileDescriptorSet`` of a protobuf message class and its imports.

    The standard schema of an MCAP protobuf channel: every ``.proto`` file the message
    needs, each after the files it imports.
    """
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor: Any) -> None:
        for dep in file_descriptor.dependencies:
            if dep.name not in seen:
                add(dep)
        if file_descriptor.name not in seen:
            seen.add(file_descriptor.name)
            file_descriptor.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


#: Colours (r, g, b) of the robots' markers, in scenario order.
_COLOURS = ((0.90, 0.30, 0.20), (0.20, 0.55, 0.90), (0.25, 0.75, 0.35), (0.85, 0.65, 0.15))


class _Poses:
    """Collects the state messages of each tick; emits the poses of complete ticks."""

    def __init__(self, robots: list[str]) -> None:
        from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        self.PosesInFrame, self.SceneUpdate = PosesInFrame, SceneUpdate
        self.robots = list(robots)
        self.pending: dict[int, dict[str, tuple[dict[str, Any], LoggedMessage]]] = {}

    def add(self, d: dict[str, Any], msg: LoggedMessage) -> tuple[int, int, list[Any]] | None:
        """Take one state; at the tick's last robot, return (log time, publish time, states)."""
        if d["robot"] not in self.robots:
            return None  # not a robot of the scenario: exported, but not drawn
        tick = self.pending.setdefault(d["k"], {})
        tick[d["robot"]] = (d, msg)
        if len(tick) < len(self.robots):
            return None
        del self.pending[d["k"]]
        states = [tick[r] for r in self.robots]
        return msg.log_time, max(m.publish_time for _, m in states), [s for s, _ in states]

    @staticmethod
    def _pose(pose: Any, d: dict[str, Any], z: float = 0.0) -> None:
        pose.position.x, pose.position.y, pose.position.z = float(d["x"]), float(d["y"]), z
        half = float(d["theta"]) / 2.0
        pose.orientation.x, pose.orientation.y = 0.0, 0.0
        pose.orientation.z, pose.orientation.w = math.sin(half), math.cos(half)

    def poses(self, log_time: int, states: list[dict[str, Any]]) -> bytes:
        m = self.PosesInFrame()
        m.timestamp.FromNanoseconds(log_time)
        m.frame_id = FRAME_ID
        for d in states:
            self._pose(m.poses.add(), d)
        return m.SerializeToString()

    def scene(self, log_time: int, states: list[dict[str, Any]]) -> bytes:
        m = self.SceneUpdate()
        for i, d in enumerate(states):
            r, g, b = _COLOURS[i % len(_COLOURS)]
            e = m.entities.add()
            e.timestamp.FromNanoseconds(log_time)
            e.frame_id = FRAME_ID
            e.id = d["robot"]
            cube = e.cubes.add()
            self._pose(cube.pose, d, 0.05)
            cube.size.x, cube.size.y, cube.size.z = 0.30, 0.20, 0.10
            cube.color.r, cube.color.g, cube.color.b, cube.color.a = r, g, b, 0.8
            arrow = e.arrows.add()
            self._pose(arrow.pose, d, 0.12)
            arrow.shaft_length, arrow.shaft_diameter = 0.25, 0.04
            arrow.head_length, arrow.head_diameter = 0.10, 0.09
            arrow.color.r, arrow.color.g, arrow.color.b, arrow.color.a = r, g, b, 1.0
            text = e.texts.add()
            self._pose(text.pose, d, 0.35)
            text.billboard, text.scale_invariant, text.font_size = True, True, 14.0
            text.color.r = text.color.g = text.color.b = text.color.a = 1.0
            text.text = d["robot"]
        return m.SerializeToString()


def _attachments(path: Path) -> list[Any]:
    """The attachment records of ``path``, in file order (chunks are not decompressed)."""
    from mcap.exceptions import McapError
    from mcap.records import Attachment
    from mcap.stream_reader import StreamReader

    found = []
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream, emit_chunks=True).records:
                if isinstance(record, Attachment):
                    found.append(record)
        except (McapError, ValueError, EOFError, OSError, KeyError):
            pass  # a salvaged file's truncated tail
    return found


def _platoon_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return "unknown"


def _json_bytes(d: Any) -> bytes:
    return json.dumps(d, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()


def export_json(src: Source, out: Path, *, force: bool = False) -> ExportResult:
    """Write the log as a JSON MCAP file ``out``, with the poses for Foxglove."""
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.writer import CompressionType, Writer

    check_output(src.log.path, out, "json", force)
    out.parent.mkdir(parents=True, exist_ok=True)
    part = out.with_name(out.name + ".part")
    result = ExportResult(output=out, files=[out])
    try:
        with part.open("wb") as stream:
            writer = Writer(stream, chunk_size=1 << 20, compression=CompressionType.ZSTD)
            writer.start(profile="", library=f"platoon {_platoon_version()} export")
            schemas: dict[str, int] = {}
            channels: dict[str, int] = {}

            def channel(topic: str, kind: str) -> int:
                if topic not in channels:
                    if kind not in schemas:
                        body = UNDECODABLE_SCHEMA if kind == "undecodable" else None
                        schemas[kind] = writer.register_schema(
                            name=f"platoon.{kind}",
                            encoding="jsonschema",
                            data=_json_bytes(body or json_schema(kind, src.run)),
                        )
                    channels[topic] = writer.register_channel(
                        topic=topic, message_encoding="json", schema_id=schemas[kind]
                    )
                return channels[topic]

            poses = _Poses(src.robots)
            poses_ch = writer.register_channel(
                topic=POSES_TOPIC,
                message_encoding="protobuf",
                schema_id=writer.register_schema(
                    name=PosesInFrame.DESCRIPTOR.full_name,
                    encoding="protobuf",
                    data=file_descriptor_set(PosesInFrame),
                ),
            )
            scene_ch = writer.register_channel(
                topic=SCENE_TOPIC,
                message_encoding="protobuf",
                schema_id=writer.register_schema(
                    name=SceneUpdate.DESCRIPTOR.full_name,
                    encoding="protobuf",
                    data=file_descriptor_set(SceneUpdate),
                ),
            )
            sequence = 0

            def write(cid: int, log_time: int, publish_time: int, data: bytes) -> None:
                nonlocal sequence
                writer.add_message(
                    channel_id=cid,
                    log_time=log_time,
                    publish_time=publish_time,
                    sequence=sequence,
                    data=data,
                )
                sequence += 1

            for msg, route, d in src.decoded():
                result.messages += 1
                if isinstance(d, str):
                    result.undecodable += 1
                    body = {"topic": msg.topic, "reason": d, "data_hex": msg.data.hex()}
                    cid = channel(UNDECODABLE_TOPIC, "undecodable")
                    write(cid, msg.log_time, msg.publish_time, _json_bytes(body))
                    continue
                assert route is not None
                result.per_topic[msg.topic] = result.per_topic.get(msg.topic, 0) + 1
                cid = channel(msg.topic, route.type)
                write(cid, msg.log_time, msg.publish_time, _json_bytes(d))
                if route.type == "state":
                    done = poses.add(d, msg)
                    if done is not None:
                        log_time, publish_time, states = done
                        write(poses_ch, log_time, publish_time, poses.poses(log_time, states))
                        write(scene_ch, log_time, publish_time, poses.scene(log_time, states))
                        result.pose_ticks += 1
            result.incomplete_ticks = len(poses.pending)
            for name, meta in src.log.metadata.items():
                writer.add_metadata(name, meta)
            writer.add_metadata(
                METADATA_EXPORT,
                {
                    "source": json.dumps(str(src.log.path)),
                    "source_complete": json.dumps(src.log.complete),
                    "undecodable": json.dumps(result.undecodable),
                    "incomplete_pose_ticks": json.dumps(result.incomplete_ticks),
                },
            )
            for att in _attachments(src.log.path):
                writer.add_attachment(
                    create_time=att.create_time,
                    log_time=att.log_time,
                    name=att.name,
                    media_type=att.media_type,
                    data=att.data,
                )
            writer.finish()
        os.replace(part, out)
    finally:
        part.unlink(missing_ok=True)
    result.channels = len(result.per_topic)
    return result


# --------------------------------------------------------------------------- summary


def summary_line(src: Source, fmt: str, r: ExportResult) -> str:
    exported = r.messages - r.undecodable
    head = f"platoon-export {src.run}: "
    if fmt == "csv":
        return (
            f"{head}{exported} of {r.messages} messages on {r.channels} channels in "
            f"{len(r.files)} CSV files, {r.undecodable} undecodable -> {r.output}/"
        )
    text = (
        f"{head}{exported} of {r.messages} messages on {r.channels} channels as JSON, "
        f"{r.undecodable} undecodable, {r.pose_ticks} ticks of poses"
    )
    if r.incomplete_ticks:
        text += f" ({r.incomplete_ticks} incomplete ticks left out)"
    return f"{text} -> {r.output}"
