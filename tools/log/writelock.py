"""The "a recorder is writing this file" lock: advisory, on the log while it is written.

The recorder holds an exclusive ``flock`` on its open file until it closes it
(:func:`hold`); the kernel drops the lock when the process ends, however it ends, SIGKILL
included. ``platoon info`` and ``platoon cat`` ask for a shared lock without waiting
(:func:`held`): refused means a writer is still at work, so a file without a summary is
being written, not salvaged.

The lock is advisory and only informs: a recorder that cannot take it records all the
same, and where ``flock`` does not exist (not POSIX) or does not work (some network file
systems), :func:`held` answers None, "cannot tell".
"""

from __future__ import annotations

from pathlib import Path
from typing import IO, Any

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl: Any = None  # type: ignore[no-redef]

__all__ = ["held", "hold"]


def hold(stream: IO[bytes]) -> bool:
    """Take the writer's lock on the open file ``stream``; False if it cannot be taken."""
    if fcntl is None:
        return False
    try:
        fcntl.flock(stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False  # held by someone else, or unsupported here: record unlocked
    return True


def held(path: Path) -> bool | None:
    """True if a writer holds the lock on ``path``, False if none does, None if unknown."""
    if fcntl is None:
        return None
    try:
        with Path(path).open("rb") as stream:
            try:
                fcntl.flock(stream.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(stream.fileno(), fcntl.LOCK_UN)
            return False
    except OSError:
        return None  # gone, unreadable, or no flock on this file system
