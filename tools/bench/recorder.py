"""The recorder figure of ``platoon bench``: the rate one recorder sustains, with no loss.

The bench process plays the world: it serves the scenario query and holds the world's
liveliness token, as ``platoon record`` expects, and publishes ``state`` messages (the
real encoding, sequence numbers from 0) on one key as fast as ``BLOCK`` congestion
control lets it. Then it withdraws its token; the recorder writes what it received and
exits. The rate is the message count over the wall time from the first publication to
the recorder's ``finished`` line, less the recorder's fixed wait after the world leaves
(:data:`platoon.tools.log.recorder.TAIL_S`, which starts only once it has handled every message
queued before the token's end), so a recorder that queues faster than it writes is not
flattered. Loss and gaps come from the recorder's own statistics.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path
from typing import IO, Any

import zenoh

from platoon.protocol.bus import DATA_QOS, Inbox
from platoon.protocol.keys import RunKeys
from platoon.protocol.wire import ScenarioMsg, StateMsg, encode
from platoon.tools.bench.chain import chain_scenario, platoon_argv
from platoon.tools.bus.config import hub_config, reserved_loopback_endpoint
from platoon.tools.launch.children import DIE_WITH_PARENT_ENV
from platoon.tools.log.recorder import TAIL_S

__all__ = ["sustained_rate"]

#: Wall seconds to wait for the recorder to come up, and to finish.
RECORDER_TIMEOUT_S = 120.0


def _pump(stream: IO[str], sink: Any) -> None:
    for line in stream:
        sink(line.strip())
    sink("")


def _until(inbox: Inbox, word: str, on_query: Any, what: str) -> None:
    deadline = time.monotonic() + RECORDER_TIMEOUT_S
    while True:
        got = inbox.get(max(0.0, deadline - time.monotonic()))
        if got is None:
            raise RuntimeError(f"the recorder did not {what} within {RECORDER_TIMEOUT_S:g} s")
        tag, item = got
        if tag == "query":
            on_query(item)
        elif tag == "line" and item.endswith(f": {word}"):
            return
        elif tag == "line" and item == "":
            raise RuntimeError(f"the recorder exited before it could {what}")


def sustained_rate(messages: int, out: Path) -> dict[str, Any]:
    """Publish ``messages`` state messages to a ``platoon record``; return rate and loss."""

    out.mkdir(parents=True, exist_ok=True)
    run = "benchrec"
    keys = RunKeys(run)
    scenario = chain_scenario(out / "scenario.toml", 1, 1.0)
    served = encode(
        ScenarioMsg(
            run=run,
            seq=0,
            k=0,
            text=scenario.read_text(),
            source=str(scenario),
            seed=None,
            noise_free=False,
        )
    )
    inbox = Inbox()
    stats_path = out / "recorder.json"
    with reserved_loopback_endpoint() as endpoint, zenoh.open(hub_config([endpoint])) as session:
        session.declare_queryable(keys.scenario, inbox.sink("query"))
        token = session.liveliness().declare_token(keys.alive_world)
        pub = session.declare_publisher(keys.state("leader"), **DATA_QOS)
        argv = platoon_argv(
            "record",
            "--run",
            run,
            "-o",
            str(out / "bench.mcap"),
            "--connect",
            endpoint,
            "--stats",
            str(stats_path),
        )
        env = {**os.environ, DIE_WITH_PARENT_ENV: str(os.getpid())}
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        try:
            stdout = proc.stdout
            if stdout is None:
                raise RuntimeError("the recorder has no stdout pipe")
            threading.Thread(target=_pump, args=(stdout, inbox.sink("line")), daemon=True).start()

            def reply(query: zenoh.Query) -> None:
                with query:
                    query.reply(keys.scenario, served)

            _until(inbox, "ready", reply, "come up")
            t0 = time.perf_counter()
            for k in range(messages):
                msg = StateMsg(
                    run=run,
                    seq=k,
                    k=k,
                    robot="leader",
                    x=0.1,
                    y=0.2,
                    theta=0.3,
                    v=0.4,
                    applied=(0.5, 0.6),
                    requested=(0.5, 0.6),
                )
                pub.put(encode(msg))
            published = time.perf_counter() - t0
            token.undeclare()
            _until(inbox, "finished", reply, "finish")
            wall = time.perf_counter() - t0 - TAIL_S
            proc.wait(timeout=RECORDER_TIMEOUT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    stats = json.loads(stats_path.read_text())
    got = stats["messages"].get(keys.state("leader"), 0)
    return {
        "messages": messages,
        "messages_per_s": messages / wall,
        "publish_s": published,
        "wall_s": wall,
        "lost": messages - got,
        "gaps": stats["gaps"].get(keys.state("leader"), 0),
    }
