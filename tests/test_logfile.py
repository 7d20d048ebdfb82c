"""The log reader salvages files cut anywhere, as a killed recorder leaves them."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import scenario

from platoon.protocol.bus import Inbox
from platoon.protocol.messages import Measurement
from platoon.protocol.wire import MeasMsg, encode
from platoon.tools.log.reader import LogError, open_log
from platoon.tools.log.recorder import _Recorder


def _write_log(path: Path, ticks: int, flush_every: int) -> None:
    scn = scenario("paper-5.2-formation-case2-printed")
    with path.open("wb") as stream:
        rec = _Recorder(stream, "cut", scn, Inbox())
        for k in range(ticks):
            m = Measurement(k=k, robot="f1", pos=(k * 0.5, -1.0), vel=(0.1, 0.2), theta=0.3, v=0.4)
            rec.write("platoon/cut/meas/f1", encode(MeasMsg(run="cut", seq=k, meas=m)))
            if (k + 1) % flush_every == 0:
                rec.writer.flush()
        rec.finish()


def test_complete_file_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    _write_log(path, 500, 50)
    log = open_log(path)
    assert log.complete and len(log.messages) == 500
    assert [m.log_time for m in log.messages] == [k * 10_000_000 for k in range(500)]
    assert log.run["run"] == "cut" and "paper-formation-case2" in log.scenario_text


def test_every_cut_point_salvages_whole_chunks(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    _write_log(path, 400, 40)
    data = path.read_bytes()
    full = open_log(path)
    chunk_sizes = 40
    cut = tmp_path / "cut.mcap"
    for end in range(200, len(data), max(1, len(data) // 300)):
        cut.write_bytes(data[:end])
        try:
            log = open_log(cut)
        except LogError:
            # Only a cut before the first complete record may be unreadable.
            assert end < 2000
            continue
        n = len(log.messages)
        assert log.messages == full.messages[:n]
        assert not log.complete or end == len(data)
        # Everything but the chunk being written survives: whole chunks of 40 messages.
        assert n % chunk_sizes == 0 or n == 400


def test_not_an_mcap_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(LogError, match=r"bad\.mcap"):
        open_log(bad)
    with pytest.raises(LogError, match=r"nope\.mcap"):
        open_log(tmp_path / "nope.mcap")
