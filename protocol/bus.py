"""How every process uses the bus: QoS per key class, and the inbox of the main loop.

QoS (docs/protocol.md, "QoS"):

- Control keys (``meas``, ``cmd``) use congestion control ``BLOCK``, so a message is never
  dropped silently under load, and ``express``, so it is sent at once instead of being
  batched. Commands get the highest priority (``REAL_TIME``), measurements the next
  (``INTERACTIVE_HIGH``).
- Ground truth, gains and events also use ``BLOCK`` (nothing may be lost from the record)
  at the default data priority, and are batched.

Subscribers never do work in Zenoh's callback thread: their callback only appends the
sample to an :class:`Inbox` (a :class:`queue.Queue`); the main loop receives from it with a
timeout and does all decoding and all Zenoh calls. One inbox per process lets the main
loop wait on several sources (subscribers, liveliness, queries) with one deadline.
"""

from __future__ import annotations

import queue
from collections.abc import Callable
from typing import Any, Final

import zenoh

__all__ = ["CMD_QOS", "DATA_QOS", "MEAS_QOS", "Inbox"]

MEAS_QOS: Final[dict[str, Any]] = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "priority": zenoh.Priority.INTERACTIVE_HIGH,
    "express": True,
}
CMD_QOS: Final[dict[str, Any]] = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "priority": zenoh.Priority.REAL_TIME,
    "express": True,
}
DATA_QOS: Final[dict[str, Any]] = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "priority": zenoh.Priority.DATA,
    "express": False,
}


class Inbox:
    """A thread-safe queue of ``(tag, item)`` fed by Zenoh callbacks, drained by the main loop."""

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()

    def sink(self, tag: str) -> Callable[[Any], None]:
        """A callback for Zenoh that only enqueues ``(tag, item)``: no Zenoh call, no work."""
        put = self._queue.put

        def callback(item: Any) -> None:
            put((tag, item))

        return callback

    def get(self, timeout: float | None) -> tuple[str, Any] | None:
        """The next ``(tag, item)``, or None after ``timeout`` seconds (None: wait forever)."""
        try:
            if timeout is not None and timeout <= 0.0:
                return self._queue.get_nowait()
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None
