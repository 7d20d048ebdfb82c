"""What watching a run costs: lockstep ticks/s without a view, with one, and watched.

Three variants of the same recorded lockstep chain run, interleaved per repetition so
that a drift of the machine's load hits them alike:

- ``off``: ``platoon run`` as usual;
- ``served``: with ``--view`` and no client (the view subscribes and draws, and the
  Foxglove server sends nothing);
- ``watched``: with ``--view --view-wait`` and a client of the Foxglove WebSocket protocol
  in this process that subscribes to every channel the view advertises and reads every
  frame (as the app does; it decodes nothing). The run starts once it has subscribed.
"""

from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path
from typing import IO, Any, cast

from platoon.tools.bench import BenchError
from platoon.tools.bench.chain import platoon_argv

__all__ = ["VARIANTS", "view_run"]

VARIANTS = ("off", "served", "watched")

#: Wall seconds to wait for the view's address and for the client's handshake.
CONNECT_TIMEOUT_S = 60.0


class _Watcher(threading.Thread):
    """A Foxglove WebSocket client that subscribes to everything and counts frames."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.frames = 0
        self.error: str | None = None

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        try:
            with connect(
                self.url, subprotocols=["foxglove.sdk.v1"], open_timeout=CONNECT_TIMEOUT_S
            ) as ws:
                subscribed = 0
                try:
                    while True:
                        frame = ws.recv(timeout=CONNECT_TIMEOUT_S)
                        if isinstance(frame, bytes):
                            self.frames += 1
                            continue
                        # The server advertises its channels in several messages: take
                        # each as it comes.
                        msg = json.loads(frame)
                        if msg.get("op") == "advertise":
                            subs = []
                            for ch in msg["channels"]:
                                subscribed += 1
                                subs.append({"id": subscribed, "channelId": ch["id"]})
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                except ConnectionClosed:
                    return
        except (OSError, TimeoutError, ValueError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"


def view_run(path: Path, out: Path, variant: str) -> tuple[dict[str, Any], int]:
    """One lockstep run of ``path`` in ``variant``; returns ``(world.json, frames read)``."""
    argv = platoon_argv("run", str(path), "--out", str(out), "--no-plots", "-q")
    argv.append("--allow-failed-checks")
    if variant != "off":
        argv += ["--view", "--view-port", "0"]
    if variant == "watched":
        argv.append("--view-wait")
    proc = subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, bufsize=1
    )
    watcher = None
    tail: list[str] = []
    try:
        for line in cast(IO[str], proc.stderr):  # a pipe, opened above
            tail = [*tail[-4:], line.rstrip("\n")]
            if variant == "watched" and watcher is None and ": view: ws://" in line:
                watcher = _Watcher(line.rsplit("view: ", 1)[1].strip())
                watcher.start()
        status = proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if status != 0:
        raise BenchError(f"platoon run {path.name} ({variant} view): {tail[-1] if tail else ''}")
    frames = 0
    if watcher is not None:
        watcher.join(CONNECT_TIMEOUT_S)
        if watcher.error is not None:
            raise BenchError(f"the view's client failed: {watcher.error}")
        frames = watcher.frames
    return json.loads((out / "world.json").read_text()), frames
