"""``platoon cat``, ``platoon recover`` and ``info`` on unfinished files, on real MCAP logs.

The logs are a real recorded distributed run (``conftest.recorded_case2``), copies of it
cut at record boundaries and inside records, copies with a damaged chunk, a file written
with the recorder's own writer (for payloads that do not decode), and a file whose real
recorder process is killed with SIGKILL mid-run.
"""

from __future__ import annotations

import fnmatch
import json
import re
import signal
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import pytest
from helpers import (
    CLI_TIMEOUT_S,
    BusProbe,
    Child,
    platoon_argv,
    reserve_endpoint,
    run_cli,
    scenario,
    short_scenario,
)
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from platoon.protocol.bus import Inbox
from platoon.protocol.messages import Measurement
from platoon.protocol.wire import MeasMsg, encode
from platoon.tools.log.cat import select
from platoon.tools.log.export import Source
from platoon.tools.log.info import STATE_BEING_WRITTEN, STATE_SALVAGED, describe
from platoon.tools.log.reader import LogError, LoggedMessage, open_log
from platoon.tools.log.recorder import _Recorder
from platoon.tools.log.recover import METADATA_RECOVER, RecoverError, recover

RUN_TIMEOUT_S = 120


@pytest.fixture(scope="module")
def log_path(recorded_case2: Path) -> Path:
    """The session log of a real recorded distributed run."""
    return recorded_case2 / "session.mcap"


def _layout(path: Path) -> tuple[list[Any], int]:
    """The chunk indexes of a complete file, and its size."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 3, "need a few chunks"
    return list(summary.chunk_indexes), path.stat().st_size


def _cut(src: Path, dest: Path, end: int) -> Path:
    dest.write_bytes(src.read_bytes()[:end])
    return dest


def _rel(topic: str) -> str:
    return topic.split("/", 2)[2]


def _numbers(x: Any) -> list[float]:
    """Every number in a JSON value."""
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return []
    if isinstance(x, (int, float)):
        return [x]
    if isinstance(x, dict):
        return [n for v in x.values() for n in _numbers(v)]
    return [n for v in x for n in _numbers(v)]


def _negative_tokens(text: str) -> list[str]:
    """Tokens of ``text`` that read as a negative number."""
    found = []
    for tok in re.split(r"[\s│┃|(),;=]+", text):
        tok = tok.rstrip(".:")
        try:
            if float(tok) < 0:
                found.append(tok)
        except ValueError:
            continue
    return found


def _subsequence(part: list[LoggedMessage], whole: list[LoggedMessage]) -> bool:
    it = iter(whole)
    return all(any(m == w for w in it) for m in part)


# --------------------------------------------------------------------------- cat


def test_cat_json_prints_every_message_once_in_log_order(log_path: Path) -> None:
    res = run_cli("cat", str(log_path), "--json")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    messages = open_log(log_path).messages
    assert len(lines) == len(messages)
    objs = [json.loads(line) for line in lines]
    # Each key's lines are that key's messages, in recorded order, decoded as msgpack.
    by_key: dict[str, list[LoggedMessage]] = {}
    for m in messages:
        by_key.setdefault(m.topic, []).append(m)
    seen: Counter[str] = Counter()
    for obj in objs:
        m = by_key[obj["key"]][seen[obj["key"]]]
        seen[obj["key"]] += 1
        assert obj["log_time_ns"] == m.log_time and obj["publish_time_ns"] == m.publish_time
        assert obj["message"] == msgpack.unpackb(m.data, raw=False)
        assert obj["type"] == obj["message"]["type"] and "error" not in obj
    assert seen == Counter({k: len(v) for k, v in by_key.items()})
    times = [o["log_time_ns"] for o in objs]
    assert times == sorted(times)


def test_cat_selection_limit_and_human_lines(log_path: Path) -> None:
    messages = open_log(log_path).messages
    args = ("--keys", "state/*", "--keys", "faults", "--exclude", "state/f2")
    res = run_cli("cat", str(log_path), *args, "--start", "1", "--end", "2.5")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()

    def chosen(m: LoggedMessage) -> bool:
        key = _rel(m.topic)
        inside = 1_000_000_000 <= m.log_time <= 2_500_000_000
        return (
            inside
            and (fnmatch.fnmatchcase(key, "state/*") or key == "faults")
            and (key != "state/f2")
        )

    expected = [m for m in messages if chosen(m)]
    assert expected and len(lines) == len(expected)
    assert Counter(line.split()[1] for line in lines) == Counter(_rel(m.topic) for m in expected)
    for line in lines:
        t, _key, *fields = line.split()
        assert 1.0 <= float(t) <= 2.5 and fields and all("=" in f for f in fields[:2])
    limited = run_cli("cat", str(log_path), *args, "--start", "1", "--end", "2.5", "-n", "7")
    assert limited.returncode == 0 and limited.stdout.splitlines() == lines[:7]
    # The time window is checked as `replay` checks it.
    bad = run_cli("cat", str(log_path), "--start", "3", "--end", "1")
    assert bad.returncode == 2 and "--start 3 is after --end 1" in bad.stderr


def test_cat_into_a_closed_pipe_exits_quietly(log_path: Path) -> None:
    proc = subprocess.Popen(
        platoon_argv("cat", str(log_path)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stderr is not None
        first = proc.stdout.readline()
        proc.stdout.close()  # like `head -1`: the rest no longer has a reader
        err = proc.stderr.read()
        assert proc.wait(timeout=CLI_TIMEOUT_S) == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert first.strip() and err == ""
    # The whole output is far more than a pipe holds, so the writes did hit the closed pipe.
    assert len(run_cli("cat", str(log_path)).stdout) > 1 << 17


def test_cat_prints_and_counts_payloads_that_do_not_decode(tmp_path: Path) -> None:
    path = tmp_path / "mixed.mcap"
    scn = scenario("paper-5.2-formation-case2-printed")
    with path.open("wb") as stream:
        rec = _Recorder(stream, "mixed", scn, Inbox())
        for k in range(6):
            m = Measurement(k=k, robot="f1", pos=(k * 0.5, -1.0), vel=(0.1, 0.2), theta=0.3, v=0.4)
            rec.write("platoon/mixed/meas/f1", encode(MeasMsg(run="mixed", seq=k, meas=m)))
            if k in (2, 4):
                rec.write("platoon/mixed/meas/f1", b"\xc1 not msgpack")
        rec.finish()
    text = run_cli("cat", str(path))
    assert text.returncode == 0, text.stderr
    lines = text.stdout.splitlines()
    assert len(lines) == 8
    bad = [line for line in lines if "UNDECODABLE" in line]
    assert len(bad) == 2 and all(line.split()[1] == "meas/f1" for line in bad)
    assert "2 of the 8 messages printed did not decode" in text.stderr
    as_json = run_cli("cat", str(path), "--json")
    objs = [json.loads(line) for line in as_json.stdout.splitlines()]
    errors = [o for o in objs if o["type"] is None]
    assert len(errors) == 2 and all(o["error"] and "message" not in o for o in errors)
    assert bytes.fromhex(errors[0]["data_hex"]) == b"\xc1 not msgpack"


def test_cat_reads_a_salvaged_file_as_far_as_the_reader(log_path: Path, tmp_path: Path) -> None:
    chunks, size = _layout(log_path)
    middle = chunks[len(chunks) // 2]
    for end in (size - 10, middle.chunk_start_offset + middle.chunk_length // 2):
        cut = _cut(log_path, tmp_path / "cut.mcap", end)
        salvaged = open_log(cut)
        assert not salvaged.complete
        assert Counter(select(Source.open(cut))) == Counter(salvaged.messages)
    res = run_cli("cat", str(cut), "--json")
    assert res.returncode == 0, res.stderr
    assert len(res.stdout.splitlines()) == len(salvaged.messages) < len(open_log(log_path).messages)
    assert "salvaged" in res.stderr


# --------------------------------------------------------------------------- recover


def test_recover_of_an_intact_file_loses_nothing(log_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "clean.mcap"
    res = run_cli("recover", str(log_path), "-o", str(out), "--json")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["lost"] is False and report["messages_lost"] == 0
    assert report["truncated"] is False and report["tail_bytes"] == 0
    original, copy = open_log(log_path), open_log(out)
    assert copy.complete and copy.messages == original.messages and not copy.lost_data
    assert copy.attachments == original.attachments
    assert {k: v for k, v in copy.metadata.items() if k != METADATA_RECOVER} == original.metadata
    assert {c["topic"]: c["recovered"] for c in report["channels"]} == dict(
        Counter(m.topic for m in original.messages)
    )
    # The verdict from the copy is the verdict from the original.
    verdicts = [run_cli("check", str(p), "-q", "--json") for p in (log_path, out)]
    assert verdicts[0].returncode == verdicts[1].returncode
    a, b = (json.loads(v.stdout) for v in verdicts)
    assert a["verdict"] == b["verdict"] and a["recorded_ticks"] == b["recorded_ticks"]
    text = run_cli("recover", str(log_path), "-o", str(out), "--force")
    assert text.returncode == 0 and "nothing lost" in text.stdout.splitlines()[-1]


def test_recover_of_a_truncated_file_is_an_indexed_prefix(log_path: Path, tmp_path: Path) -> None:
    chunks, size = _layout(log_path)
    original = open_log(log_path).messages
    second = chunks[1]
    ends = {
        # Killed between two flushes: the file ends right after a chunk's message indexes.
        "record boundary": second.chunk_start_offset
        + second.chunk_length
        + second.message_index_length,
        "inside a chunk": chunks[-2].chunk_start_offset + chunks[-2].chunk_length // 2,
        "inside a record header": chunks[2].chunk_start_offset + 5,
        "inside the summary": size - 10,
    }
    for what, end in ends.items():
        cut = _cut(log_path, tmp_path / "cut.mcap", end)
        out = tmp_path / f"rec-{end}.mcap"
        result = recover(cut, out)
        recovered = open_log(out)
        n = len(recovered.messages)
        assert recovered.complete, what
        with out.open("rb") as f:
            stats = make_reader(f).get_summary().statistics
        assert stats.message_count == n == result.messages, what
        assert recovered.messages == original[:n], what
        # What the salvaging reader reads, recover writes, and says where it stopped.
        salvaged = open_log(cut)
        assert n == len(salvaged.messages) and result.read_bytes <= end, what
        if what == "inside the summary":
            assert not result.lost and result.messages_lost == 0 and n == len(original)
            continue
        assert result.lost and result.truncated, what
        assert result.read_bytes == salvaged.salvaged_bytes, what
        assert result.tail_bytes == end - result.read_bytes, what
        assert (result.tail_bytes == 0) == (what == "record boundary"), what
        # Without a summary the number lost in the tail cannot be known: the report says
        # so, and its lower bound is not more than what was really lost.
        assert result.messages_lost is None
        assert 0 <= result.messages_lost_at_least <= len(original) - n
        assert sum(result.recovered.values()) == n and n < len(original)
        assert METADATA_RECOVER in recovered.metadata, what
        # The copy is complete, but the run in it is not: the verdict still says so.
        assert recovered.complete and recovered.lost_data, what
    # Through the CLI: exit 1 (something lost, the file written), readable by every tool.
    cut = _cut(log_path, tmp_path / "cut.mcap", ends["inside a chunk"])
    out = tmp_path / "cli.mcap"
    res = run_cli("recover", str(cut), "-o", str(out))
    assert res.returncode == 1, res.stderr
    assert "truncated" in res.stdout and "LOST an unknown number" in res.stdout
    info = json.loads(run_cli("info", str(out), "--json").stdout)
    assert info["complete"] and info["messages"] == len(open_log(out).messages)
    assert info["recovered"]["truncated"] is True and info["recovered"]["messages_lost"] is None
    cat = run_cli("cat", str(out), "--json")
    assert len(cat.stdout.splitlines()) == info["messages"]
    checked = run_cli("check", str(out), "-q", "--json")
    assert checked.returncode in (0, 1, 8), checked.stderr
    assert json.loads(checked.stdout)["salvaged"] is True


def test_recover_skips_a_damaged_chunk_and_counts_its_messages(
    log_path: Path, tmp_path: Path
) -> None:
    chunks, _ = _layout(log_path)
    original = open_log(log_path).messages
    middle = chunks[len(chunks) // 2]
    data = bytearray(log_path.read_bytes())
    # A byte in the middle of the chunk's compressed records.
    data[middle.chunk_start_offset + middle.chunk_length - middle.compressed_size // 2] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    out = tmp_path / "rec.mcap"
    res = run_cli("recover", str(damaged), "-o", str(out), "--json")
    assert res.returncode == 1, res.stderr
    report = json.loads(res.stdout)
    (skipped,) = report["skipped_chunks"]
    assert skipped["offset"] == middle.chunk_start_offset and skipped["reason"]
    got = open_log(out).messages
    assert 0 < len(got) < len(original) and _subsequence(got, original)
    # The summary's statistics survive: the loss is exact, in all and per channel.
    assert report["messages_lost"] == len(original) - len(got)
    assert sum(skipped["lost"].values()) == len(original) - len(got)
    want, have = Counter(m.topic for m in original), Counter(m.topic for m in got)
    assert {c["topic"]: c["lost"] for c in report["channels"]} == {
        t: want[t] - have[t] for t in want
    }


def test_recover_checks_chunk_and_attachment_crcs(tmp_path: Path) -> None:
    """A file of the mcap library's writer, uncompressed, so a flipped byte still decodes."""
    path = tmp_path / "plain.mcap"
    with path.open("wb") as stream:
        w = Writer(stream, compression=CompressionType.NONE, enable_data_crcs=True)
        w.start(profile="x", library="test")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic="/a", message_encoding="json", schema_id=sid)
        for i in range(30):
            w.add_message(ch, log_time=i, publish_time=i, data=b'"payload %02d"' % i)
            if i % 10 == 9:
                w.flush()  # three chunks of ten
        w.add_attachment(create_time=0, log_time=0, name="a.txt", media_type="t", data=b"AAAA")
        w.add_metadata("m", {"k": "v"})
        w.finish()
    intact = recover(path, tmp_path / "intact.mcap")
    assert not intact.lost and not intact.notes and intact.messages == 30
    data = bytearray(path.read_bytes())
    data[data.index(b"payload 15")] ^= 0x01  # inside the second chunk
    data[data.index(b"AAAA")] ^= 0x01  # inside the attachment
    path.write_bytes(bytes(data))
    result = recover(path, tmp_path / "out.mcap")
    assert [c.reason for c in result.skipped_chunks] == ["CRC mismatch"]
    assert result.skipped_chunks[0].lost == {"/a": 10}
    assert [r.kind for r in result.skipped_records] == ["attachment"]
    assert result.messages == 20 and result.messages_lost == 10 and result.lost
    with (tmp_path / "out.mcap").open("rb") as f:
        reader = make_reader(f)
        got = list(reader.iter_messages())
        meta = [m.name for m in reader.iter_metadata()]
    assert [m.data for _, _, m in got] == [
        b'"payload %02d"' % i for i in (*range(10), *range(20, 30))
    ]
    assert {(s.name, s.encoding, s.data) for s, _, _ in got} == {("s", "jsonschema", b"{}")}
    assert meta == ["m", METADATA_RECOVER]
    # A damaged record outside the chunks (no CRC of its own) fails the data section's CRC.
    data[data.index(b"\x01\x00\x00\x00k")] ^= 0x01
    path.write_bytes(bytes(data))
    again = recover(path, tmp_path / "out.mcap", force=True)
    assert any("data section's CRC" in n for n in again.notes)


def test_recover_refuses_its_input_and_bad_files(log_path: Path, tmp_path: Path) -> None:
    cut = _cut(log_path, tmp_path / "cut.mcap", log_path.stat().st_size // 2)
    before = cut.read_bytes()
    res = run_cli("recover", str(cut), "-o", str(tmp_path / "." / "cut.mcap"), "--force")
    assert res.returncode == 2 and "would overwrite the input" in res.stderr
    with pytest.raises(RecoverError, match="would overwrite the input"):
        recover(cut, cut, force=True)
    assert cut.read_bytes() == before
    (tmp_path / "taken.mcap").write_bytes(b"x")
    with pytest.raises(RecoverError, match="exists"):
        recover(cut, tmp_path / "taken.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    res = run_cli("recover", str(junk), "-o", str(tmp_path / "o.mcap"))
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and "junk.mcap" in lines[0]
    for source in (tmp_path / "missing.mcap", _cut(log_path, tmp_path / "stub.mcap", 12)):
        with pytest.raises(LogError, match=source.name):
            recover(source, tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


# --------------------------------------------------------------------------- info


def test_info_on_cut_files_prints_no_negative_number(log_path: Path, tmp_path: Path) -> None:
    chunks, size = _layout(log_path)
    for end in (chunks[1].chunk_start_offset + 3, chunks[-1].chunk_start_offset + 20, size - 1):
        cut = _cut(log_path, tmp_path / "cut.mcap", end)
        info = describe(cut)
        assert info["state"] == STATE_SALVAGED and not info["complete"]
        assert all(n >= 0 for n in _numbers(info)), info["salvaged"]
        s = info["salvaged"]
        assert s["bytes_read"] + s["bytes_unread"] == s["bytes_in_file"] == end
    res = run_cli("info", str(cut))
    assert res.returncode == 0 and "SALVAGED" in res.stdout
    assert _negative_tokens(res.stdout) == [], res.stdout


def test_a_recorder_killed_mid_run(tmp_path: Path) -> None:
    """info says "being written" while a real recorder writes, "salvaged" once it is
    SIGKILLed; recover and cat read the salvaged file."""
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 8.0)
    endpoint = reserve_endpoint()
    world = Child(
        platoon_argv(
            "world",
            str(path),
            "--listen",
            endpoint,
            "--run",
            "kill",
            "--out",
            str(tmp_path / "w"),
            "--clock",
            "realtime",
            "--expect-recorder",
        )
    )
    children = [world]
    mcap = tmp_path / "kill.mcap"
    try:
        world.wait_line(": ready", 60)
        recorder = Child(
            platoon_argv("record", "--run", "kill", "-o", str(mcap), "--connect", endpoint)
        )
        children.append(recorder)
        children += [
            Child(platoon_argv("agent", "--robot", r, "--connect", endpoint, "--run", "kill"))
            for r in ("leader", "f1", "f2")
        ]
        with BusProbe(endpoint, "kill") as probe:
            probe.wait_tick(100)
            live = run_cli("info", str(mcap), "--json")
            assert live.returncode == 0, live.stderr
            assert recorder.proc.poll() is None  # it was running all along
            recorder.proc.send_signal(signal.SIGKILL)
            assert recorder.wait(30) == -signal.SIGKILL
            probe.wait_event("recorder_lost", timeout=RUN_TIMEOUT_S)
        info = json.loads(live.stdout)
        assert info["state"] == STATE_BEING_WRITTEN and info["salvaged"]["writer_lock"] is True
        assert all(n >= 0 for n in _numbers(info))
        after = run_cli("info", str(mcap))
        assert after.returncode == 0 and "SALVAGED" in after.stdout, after.stdout
        assert _negative_tokens(after.stdout) == [], after.stdout
        salvaged = open_log(mcap)
        cat = run_cli("cat", str(mcap), "--keys", "state/*", "--json")
        assert cat.returncode == 0 and "salvaged" in cat.stderr
        states = [m for m in salvaged.messages if "/state/" in m.topic]
        assert states and len(cat.stdout.splitlines()) == len(states)
        out = tmp_path / "recovered.mcap"
        res = run_cli("recover", str(mcap), "-o", str(out), "--json")
        assert res.returncode == 1, res.stderr
        report = json.loads(res.stdout)
        assert report["truncated"] and report["messages"] == len(salvaged.messages)
        assert open_log(out).messages == salvaged.messages
    finally:
        for c in children:
            c.kill()
