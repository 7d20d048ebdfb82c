"""Start a ``platoon view`` child for a command's own run (``run --view``, ``replay --view``).

The child is started before the parent opens any Zenoh session (never fork after one is
open), and it asks the kernel to end it if the parent dies.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from typing import IO, cast

from platoon.protocol.errors import PlatoonError
from platoon.tools.launch.children import DIE_WITH_PARENT_ENV, STOP_GRACE_S, platoon_exe

__all__ = ["ViewFailed", "ViewProcess", "local_endpoint", "view_argv"]

#: Wall seconds between two looks at a stop flag while waiting for the view.
POLL_S = 0.1


def view_argv(
    run: str, endpoint: str, host: str, port: int, extra: Sequence[str] = ()
) -> list[str]:
    """The command line of a view of run ``run`` on the bus at ``endpoint``."""
    return [
        platoon_exe(),
        "view",
        "--run",
        run,
        "--connect",
        endpoint,
        "--host",
        host,
        "--port",
        str(port),
        *extra,
    ]


class ViewFailed(PlatoonError, RuntimeError):
    """The view child ended before it was serving; the message is its last error line."""


class ViewProcess:
    """A running ``platoon view`` child whose stdout lines are followed by a thread.

    ``on_serving`` is called (from the reader thread) with the ``ws://`` address once
    the child serves it.
    """

    def __init__(self, argv: list[str], on_serving: Callable[[str], None]) -> None:
        env = dict(os.environ, **{DIE_WITH_PARENT_ENV: str(os.getpid())})
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
            env=env,
            # Its own session: a Ctrl-C at the terminal goes to the parent (a replay pauses
            # on the first), which stops the view when it ends.
            start_new_session=True,
        )
        self.lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self.errors: list[str] = []
        self.on_serving = on_serving
        # Both are pipes (PIPE above).
        out, err = cast(IO[str], self.proc.stdout), cast(IO[str], self.proc.stderr)
        threading.Thread(target=self._out, args=(out,), daemon=True).start()
        threading.Thread(target=self._err, args=(err,), daemon=True).start()

    def _out(self, stream: IO[str]) -> None:
        for line in stream:
            line = line.rstrip("\n")
            if ": serving " in line:
                self.on_serving(line.rsplit(": serving ", 1)[1])
            self.lines.put(line)
        self.lines.put(None)

    def _err(self, stream: IO[str]) -> None:
        for line in stream:
            self.errors.append(line.rstrip("\n"))

    def wait_for(self, word: str, timeout: float, stop: Callable[[], bool] = lambda: False) -> None:
        """Return once the view prints status ``word`` (``serving``, ``watched``, ``ready``).

        Raises :class:`ViewFailed` if it ends, stays silent for ``timeout`` seconds, or
        ``stop()`` turns true (checked every :data:`POLL_S`).
        """
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if stop():
                raise ViewFailed(f"stopped while waiting for the view to be {word}")
            if left <= 0:
                raise ViewFailed(f"the view was not {word} within {timeout:g} s")
            try:
                line = self.lines.get(timeout=min(left, POLL_S))
            except queue.Empty:
                continue
            if line is None:
                self.proc.wait()
                why = self.errors[-1] if self.errors else f"exit status {self.proc.returncode}"
                raise ViewFailed(f"the view failed: {why}")
            if line.endswith(f": {word}") or f": {word} " in line:
                return

    def stop(self) -> None:
        """Ask the view to stop (it sends its last scene), and kill it if it does not."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self) -> ViewProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def local_endpoint(endpoint: str) -> str:
    """``endpoint`` with a wildcard listen address replaced by loopback, to connect to."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]"):
        host = "127.0.0.1" if host == "0.0.0.0" else "[::1]"
    return f"{proto}/{host}:{port}"
