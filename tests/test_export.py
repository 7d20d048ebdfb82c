"""``platoon export``: CSV and JSON MCAP from a real recording, checked value by value."""

from __future__ import annotations

import copy
import csv
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import jsonschema
import msgpack
import pytest
from click.testing import CliRunner
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from helpers import run_cli
from mcap.reader import make_reader
from mcap.writer import Writer

from platoon.protocol import wire
from platoon.protocol.trajectory import Trajectory
from platoon.tools.commands.export import command as export_command
from platoon.tools.log import export
from platoon.tools.log.reader import LogFile, open_log

ROBOTS = ("leader", "f1", "f2")


@pytest.fixture(scope="module")
def recording(recorded_case2: Path) -> Path:
    """A real recorded distributed run with a fault window (``conftest.recorded_case2``)."""
    return recorded_case2


@pytest.fixture(scope="module")
def log(recording: Path) -> LogFile:
    return open_log(recording / "session.mcap")


@pytest.fixture(scope="module")
def traj(recording: Path) -> Trajectory:
    return Trajectory.load(recording / "trajectory.npz")


def _rel(topic: str) -> str:
    return topic.split("/", 2)[2]


def _same(cell: str, value: float) -> bool:
    """``cell`` reads back as exactly the double ``value``."""
    return float(cell).hex() == float(value).hex()


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _one_line(text: str) -> str:
    lines = text.splitlines()
    assert len(lines) == 1, text
    return lines[0]


def _flatten(d: dict[str, Any]) -> dict[str, Any]:
    """The CSV columns of a message map, by the documented naming rule."""
    out: dict[str, Any] = {}
    for name, v in d.items():
        if isinstance(v, list) and v and isinstance(v[0], list):
            out |= {f"{name}_{i}_{j}": x for i, r in enumerate(v) for j, x in enumerate(r)}
        elif name in ("applied", "requested"):
            out |= {f"{name}_a": None if v is None else v[0]}
            out |= {f"{name}_omega": None if v is None else v[1]}
        elif isinstance(v, list):
            out |= {f"{name}_x": v[0], f"{name}_y": v[1]}
        else:
            out[name] = v
    return out


def _check_cell(cell: str, value: Any, where: str) -> None:
    if value is None:
        assert cell == "", where
    elif isinstance(value, bool):
        assert cell == ("true" if value else "false"), where
    elif isinstance(value, float):
        assert _same(cell, value), (where, cell, value)
    elif isinstance(value, int):
        assert int(cell) == value, where
    elif isinstance(value, dict):
        assert json.loads(cell) == value, where
    else:
        assert cell == value, where


# --------------------------------------------------------------------------- CSV


def test_csv_rows_and_values_round_trip(recording: Path, log: LogFile, traj: Trajectory) -> None:
    out = recording / "csv"
    res = run_cli("export", str(recording / "session.mcap"), "--format", "csv", "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""
    summary = _one_line(res.stdout)
    counts = Counter(m.topic for m in log.messages)
    assert f"{sum(counts.values())} of {sum(counts.values())} messages" in summary

    # One file per channel, named after the key; row counts equal the recorded counts.
    names = {_rel(t).replace("/", "__") + ".csv": t for t in counts}
    assert {p.name for p in out.iterdir()} == set(names) | {"undecodable.csv"}
    assert log.recorder is not None
    assert {_rel(k): v for k, v in log.recorder["messages"].items()} == {
        _rel(t): n for t, n in counts.items()
    }
    header, bad = _read_csv(out / "undecodable.csv")
    assert header == list(export.UNDECODABLE_COLUMNS) and bad == []

    dt = log.run["dt"]
    for name, topic in names.items():
        header, rows = _read_csv(out / name)
        messages = list(log.on(topic))
        assert len(rows) == len(messages) == counts[topic], name
        first = msgpack.unpackb(messages[0].data)
        assert header == ["log_time_ns", "publish_time_ns", "sim_time_s", *_flatten(first)]
        # Every field of every message reads back exactly.
        for row, msg in zip(rows, messages, strict=True):
            d = msgpack.unpackb(msg.data)
            assert int(row["log_time_ns"]) == msg.log_time
            assert int(row["publish_time_ns"]) == msg.publish_time
            k = d.get("k")
            assert _same(row["sim_time_s"], k * dt if k is not None else msg.log_time / 1e9)
            for col, value in _flatten(d).items():
                _check_cell(row[col], value, f"{name} {col}")

    # The states are the world's trajectory, bit for bit, tick by tick. The fault window
    # made the world hold some of f2's commands; the others are the agents' own.
    assert traj.fallback[:, 2].any() and not traj.fallback[:, :2].any()
    ticks = traj.ticks
    for i, robot in enumerate(traj.robots):
        _, rows = _read_csv(out / f"state__{robot}.csv")
        assert [int(r["k"]) for r in rows] == list(range(ticks + 1))
        for r in rows:
            k = int(r["k"])
            assert _same(r["sim_time_s"], traj.t[k])
            for j, col in enumerate(("x", "y", "theta", "v")):
                assert _same(r[col], traj.state[k, i, j]), (robot, k, col)
            if k < ticks:
                assert _same(r["applied_a"], traj.cmd[k, i, 0])
                assert _same(r["applied_omega"], traj.cmd[k, i, 1])
                assert _same(r["requested_a"], traj.requested[k, i, 0])
                assert int(r["fallback"]) == traj.fallback[k, i]
                assert int(r["age"]) == traj.age[k, i]
            else:
                assert r["applied_a"] == r["applied_omega"] == r["requested_omega"] == ""
        _, rows = _read_csv(out / f"cmd__{robot}.csv")
        for r in rows:
            k = int(r["k"])
            if traj.fallback[k, i]:
                continue  # dropped by the channel: the world held the previous command
            assert _same(r["a"], traj.requested[k, i, 0])
            assert _same(r["omega"], traj.requested[k, i, 1])
            assert _same(r["u_x"], traj.u[k, i, 0]) and _same(r["u_y"], traj.u[k, i, 1])
            assert _same(r["u_fb_x"], traj.u_fb[k, i, 0])


# --------------------------------------------------------------------------- JSON


def _poses_class_from_schema(data: bytes) -> Any:
    """The PosesInFrame class built from the channel's schema alone (as a viewer does)."""
    fds = FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.PosesInFrame"))


def test_json_mcap_validates_and_carries_poses(
    recording: Path, log: LogFile, traj: Trajectory
) -> None:
    out = recording / "session-json.mcap"
    res = CliRunner().invoke(export_command, [str(recording / "session.mcap"), "--format", "json"])
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    assert f"{traj.ticks + 1} ticks of poses" in _one_line(res.stdout)
    assert out.is_file() and not out.with_name(out.name + ".part").exists()

    source: dict[str, list[Any]] = {}
    for m in log.messages:
        source.setdefault(m.topic, []).append(m)
    got: dict[str, list[Any]] = {}
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    poses: list[tuple[int, Any]] = []
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                assert schema is not None and schema.encoding == "jsonschema"
                if schema.id not in validators:
                    body = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(body)
                    validators[schema.id] = jsonschema.Draft202012Validator(body)
                value = json.loads(message.data)
                validators[schema.id].validate(value)
                got.setdefault(channel.topic, []).append((message, value, schema.name))
            elif channel.topic == export.POSES_TOPIC:
                assert channel.message_encoding == "protobuf"
                assert schema is not None and schema.encoding == "protobuf"
                assert schema.name == "foxglove.PosesInFrame"
                cls = _poses_class_from_schema(schema.data)
                assert cls.FromString(message.data).SerializeToString() == message.data
                poses.append((message.log_time, PosesInFrame.FromString(message.data)))
            else:
                assert channel.topic == export.SCENE_TOPIC
                assert schema is not None and schema.name == "foxglove.SceneUpdate"
                scene = SceneUpdate.FromString(message.data)
                assert [e.id for e in scene.entities] == list(ROBOTS)
                assert all(e.frame_id == "world" for e in scene.entities)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}

    # Every message copied, in order, with its times; JSON equal to the msgpack map.
    assert set(got) == set(source)
    for topic, messages in source.items():
        assert len(got[topic]) == len(messages), topic
        for src, (message, value, schema_name) in zip(messages, got[topic], strict=True):
            d = msgpack.unpackb(src.data)
            assert value == d and schema_name == f"platoon.{_kind(d)}"
            assert (message.log_time, message.publish_time) == (src.log_time, src.publish_time)
    state = got[f"platoon/{log.run['run']}/state/f1"]
    assert all(_same(repr(v["x"]), traj.state[v["k"], 1, 0]) for _, v, _ in state)

    # Metadata and the scenario attachment are copied.
    assert metadata["platoon.run"] == log.metadata["platoon.run"]
    assert metadata["platoon.recorder"] == log.metadata["platoon.recorder"]
    assert json.loads(metadata["platoon.export"]["source_complete"]) is True
    assert attachments["scenario.toml"].data == log.attachments["scenario.toml"]
    assert attachments["scenario.toml"].media_type == "application/toml"

    # One PosesInFrame per tick, one pose per robot, at the states' positions.
    dt_ns = round(log.run["dt"] * 1e9)
    assert [t for t, _ in poses] == [k * dt_ns for k in range(traj.ticks + 1)]
    for k, (_, p) in enumerate(poses):
        assert p.frame_id == "world"
        assert p.timestamp.ToNanoseconds() == k * dt_ns
        assert len(p.poses) == len(traj.robots) == len(ROBOTS)
        for i, pose in enumerate(p.poses):
            x, y, theta, _ = traj.state[k, i]
            assert (pose.position.x, pose.position.y, pose.position.z) == (x, y, 0.0)
            q = pose.orientation
            assert (q.x, q.y) == (0.0, 0.0)
            assert (q.z, q.w) == (math.sin(theta / 2), math.cos(theta / 2))
            # the quaternion turns the x axis to the heading
            assert math.isclose(math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z), theta)


def _kind(d: dict[str, Any]) -> str:
    return str(d["type"])


# --------------------------------------------------------------------------- schemas


def _decoder_accepts(kind: str, d: Any, run: str, topic: str) -> bool:
    data = msgpack.packb(d, use_bin_type=True)
    try:
        record = wire.decode(wire.RECORD_TYPES[kind], data, run=run, robot=None)
    except wire.ProtocolError:
        return False
    # The recorder's liveliness record must also name the channel it is on.
    return not isinstance(record, wire.LivelinessRecord) or record.key == topic


def _nest(depth: int, leaf: Any = 1.5) -> Any:
    for _ in range(depth):
        leaf = [leaf]
    return leaf


def _mutations(kind: str, base: dict[str, Any]) -> list[tuple[str, Any]]:
    """Valid and invalid variants of ``base``; the decoder decides which are which."""
    out: list[tuple[str, Any]] = [("as recorded", base), ("extra field", {**base, "more": 1})]
    out.append(("not a map", [base]))
    for name in base:
        out.append((f"no {name}", {k: v for k, v in base.items() if k != name}))
    values: list[Any] = [
        None,
        True,
        0,
        1,
        -1,
        1.5,
        2**63 - 1,
        2**63,
        "",
        "x" * 64,
        "x" * 65,
        "x" * 4097,
        [],
        [1.0],
        [1.0, 2.0],
        [1.0, 2.0, 3.0],
        [True, 1.0],
        ["a", 1.0],
        [[0.0] * 4] * 2,
        [[0.0] * 4] * 4,
        [[0.0] * 3] * 2,
        [[0.0] * 4, [0.0, 0.0, 0.0, True]],
        {},
        {"a": None, "b": [1, "x", {"c": False}]},
        {"a": _nest(7)},
        {"a": _nest(8)},
        {"a": _nest(8, [])},
        {"a": {"b": _nest(7)}},
    ]
    for name in base:
        if kind == "liveliness" and name == "key":
            continue  # must equal the channel's topic: the per-type schema cannot know it
        out += [(f"{name} = {v!r:.30}", {**base, name: v}) for v in values]
    out.append(("another run", {**base, "run": "other"}))
    out.append(("another type", {**base, "type": "cmd" if kind != "cmd" else "meas"}))
    return out


def _bases(log: LogFile) -> dict[str, tuple[dict[str, Any], str]]:
    bases: dict[str, tuple[dict[str, Any], str]] = {}
    for m in log.messages:
        d = msgpack.unpackb(m.data)
        bases.setdefault(d["type"], (d, m.topic))
    run = log.run["run"]
    scen = wire.ScenarioMsg(run=run, seq=0, k=3, text="a", source="s", seed=None, noise_free=True)
    bases["scenario"] = (msgpack.unpackb(wire.encode(scen)), f"platoon/{run}/scenario")
    # A live-fault request is a query, never recorded; its schema is checked all the same.
    spec = {"link": "cmd", "robot": "f1", "kind": "drop", "p": 0.5}
    ctl = wire.FaultCtlMsg(run=run, seq=0, k=0, op="add", spec=spec, robot=None, link="cmd")
    bases["fault_ctl"] = (msgpack.unpackb(wire.encode(ctl)), f"platoon/{run}/control/fault")
    return bases


def test_json_schemas_accept_exactly_what_the_decoders_accept(log: LogFile) -> None:
    run = log.run["run"]
    bases = _bases(log)
    assert set(bases) == set(export.MESSAGE_FIELDS)
    checked = Counter()
    for kind, (base, topic) in bases.items():
        schema = export.json_schema(kind, run)
        jsonschema.Draft202012Validator.check_schema(schema)
        validator = jsonschema.Draft202012Validator(schema)
        # the table and the schema name every field the sender writes, in its order
        assert list(schema["properties"]) == list(base)
        optional = {f.name for f in export.MESSAGE_FIELDS[kind] if f.wire.optional}
        assert schema["required"] == [n for n in base if n not in optional]
        for label, d in _mutations(kind, copy.deepcopy(base)):
            accepted = _decoder_accepts(kind, d, run, topic)
            valid = validator.is_valid(json.loads(json.dumps(d)))
            assert valid == accepted, (kind, label, accepted)
            checked[accepted] += 1
    assert checked[True] > 50 and checked[False] > 300


# --------------------------------------------------------------------------- salvage


def _cut_mid_chunk(src: Path, dst: Path) -> None:
    """A copy of ``src`` cut in the middle of a chunk, as a killed recorder leaves it."""
    with src.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 2
    chunk = summary.chunk_indexes[-1]  # the chunk the recorder was writing
    dst.write_bytes(src.read_bytes()[: chunk.chunk_start_offset + chunk.chunk_length // 2])


def test_salvaged_file_exports_with_a_note(recording: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    _cut_mid_chunk(recording / "session.mcap", cut)
    salvaged = open_log(cut)
    assert not salvaged.complete and len(salvaged.messages) > 1000
    counts = Counter(m.topic for m in salvaged.messages)

    res = CliRunner().invoke(export_command, [str(cut), "--format", "csv"])
    assert res.exit_code == 0, res.output
    assert "salvaged" in _one_line(res.stderr) and res.stderr.startswith("platoon: note:")
    _one_line(res.stdout)
    for topic, n in counts.items():
        _, rows = _read_csv(tmp_path / "cut-csv" / (_rel(topic).replace("/", "__") + ".csv"))
        assert len(rows) == n

    res = CliRunner().invoke(export_command, [str(cut), "--format", "json"])
    assert res.exit_code == 0, res.output
    assert "salvaged" in _one_line(res.stderr)
    with (tmp_path / "cut-json.mcap").open("rb") as f:
        reader = make_reader(f)
        copied = Counter(c.topic for _, c, _ in reader.iter_messages() if c.topic[0] != "/")
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert copied == counts
    assert json.loads(meta["platoon.export"]["source_complete"]) is False
    assert {k: v for k, v in meta.items() if k != "platoon.export"} == salvaged.metadata


def test_any_cut_exports_or_fails_in_one_line(recording: Path, tmp_path: Path) -> None:
    data = (recording / "session.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    for i, size in enumerate(range(3, len(data), max(1, len(data) // 9))):
        cut.write_bytes(data[:size])
        res = CliRunner().invoke(export_command, [str(cut), "--format", "csv", "--force"])
        assert res.exit_code in (0, 2), (size, res.exception)
        if res.exit_code == 2:
            assert _one_line(res.stderr).startswith("platoon: error: export:"), size
        elif i > 0:
            assert "salvaged" in _one_line(res.stderr)


# --------------------------------------------------------------------------- errors


def test_bad_input_is_one_line_and_exit_2(recording: Path, tmp_path: Path) -> None:
    res = run_cli("export", str(tmp_path / "missing.mcap"), "--format", "csv")
    assert res.returncode == 2
    assert _one_line(res.stderr).startswith("platoon: error: export: ")
    assert "No such file" in res.stderr and res.stdout == ""

    text = tmp_path / "text.mcap"
    text.write_text("not an mcap file\n")
    short = tmp_path / "short.mcap"
    short.write_bytes(b"\x89MC")
    corrupt = tmp_path / "corrupt.mcap"
    with (recording / "session.mcap").open("rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]  # type: ignore[union-attr]
    data = bytearray((recording / "session.mcap").read_bytes())
    frame = chunk.chunk_start_offset + chunk.chunk_length - chunk.compressed_size
    assert chunk.compression == "zstd" and data[frame : frame + 4] == b"\x28\xb5\x2f\xfd"
    data[frame : frame + 4] = b"\x00\x00\x00\x00"  # the zstd frame's magic number
    corrupt.write_bytes(bytes(data))
    foreign = tmp_path / "foreign.mcap"
    with foreign.open("wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel(topic="/x", message_encoding="json", schema_id=0)
        w.add_message(channel_id=cid, log_time=0, publish_time=0, data=b"{}")
        w.finish()
    for bad in (text, short, corrupt, foreign, tmp_path):
        for fmt in ("csv", "json"):
            res = CliRunner().invoke(export_command, [str(bad), "--format", fmt])
            assert res.exit_code == 2, (bad, res.output, res.exception)
            assert _one_line(res.stderr).startswith("platoon: error: export: "), bad
            assert res.stdout == ""

    # An existing output needs --force; the input is never overwritten.
    src = recording / "session.mcap"
    out = tmp_path / "o.mcap"
    out.write_bytes(b"old")
    res = CliRunner().invoke(export_command, [str(src), "--format", "json", "-o", str(out)])
    assert res.exit_code == 2 and "--force" in _one_line(res.stderr)
    res = CliRunner().invoke(
        export_command, [str(src), "--format", "json", "-o", str(src), "--force"]
    )
    assert res.exit_code == 2 and "input" in _one_line(res.stderr)
    assert src.read_bytes()[:8] == b"\x89MCAP0\r\n"
    res = CliRunner().invoke(export_command, [str(src), "--format", "csv", "-o", f"{src}/x/y"])
    assert res.exit_code == 2 and "is not a directory" in _one_line(res.stderr)
    # An output that cannot be written (even by root): exit 4, one line.
    args = [str(src), "--format", "json", "-o", "/proc/self/platoon-export.mcap"]
    res = CliRunner().invoke(export_command, args)
    assert res.exit_code == 4 and _one_line(res.stderr).startswith("platoon: error: export: ")


def test_undecodable_payloads_are_kept(log: LogFile, tmp_path: Path) -> None:
    run = log.run["run"]
    good = next(m for m in log.messages if m.topic.endswith("/state/leader"))
    d = msgpack.unpackb(good.data)
    bad_payloads = [
        (good.topic, b"\xc1", "not msgpack"),
        (good.topic, msgpack.packb({**d, "robot": "f1"}), "robot 'f1' on the key of robot"),
        (good.topic, msgpack.packb({**d, "x": float("nan")}), "x must be finite"),
        (f"platoon/{run}/nonsense", good.data, "not a message key"),
        (f"platoon/{run}/alive/world", msgpack.packb({**d, "type": "liveliness"}), "unknown"),
    ]
    path = tmp_path / "crafted.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="platoon")
        for name, meta in log.metadata.items():
            w.add_metadata(name, meta)
        ids: dict[str, int] = {}
        for i, (topic, data) in enumerate(
            [(good.topic, good.data)] + [b[:2] for b in bad_payloads]
        ):
            if topic not in ids:
                ids[topic] = w.register_channel(topic, message_encoding="msgpack", schema_id=0)
            w.add_message(channel_id=ids[topic], log_time=i, publish_time=100 + i, data=data)
        w.finish()

    res = CliRunner().invoke(export_command, [str(path), "--format", "csv"])
    assert res.exit_code == 0, res.output
    assert f"1 of {1 + len(bad_payloads)} messages" in res.stdout
    _, rows = _read_csv(tmp_path / "crafted-csv" / "undecodable.csv")
    assert [r["topic"] for r in rows] == [b[0] for b in bad_payloads]
    for r, (_, data, reason) in zip(rows, bad_payloads, strict=True):
        assert bytes.fromhex(r["data_hex"]) == data and reason in r["reason"]
    assert [int(r["log_time_ns"]) for r in rows] == list(range(1, len(rows) + 1))
    _, states = _read_csv(tmp_path / "crafted-csv" / "state__leader.csv")
    assert len(states) == 1

    res = CliRunner().invoke(export_command, [str(path), "--format", "json"])
    assert res.exit_code == 0, res.output
    with (tmp_path / "crafted-json.mcap").open("rb") as f:
        found = []
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic == export.UNDECODABLE_TOPIC:
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
                found.append(json.loads(message.data))
    assert [bytes.fromhex(x["data_hex"]) for x in found] == [b[1] for b in bad_payloads]
