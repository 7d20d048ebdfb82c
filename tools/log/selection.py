"""Which messages of a log a command takes, and in what order: one rule for every verb.

``platoon replay`` (:func:`platoon.tools.log.replay.plan_replay`) and ``platoon cat``
(:mod:`platoon.tools.log.cat`) select the same way:

- keys: :func:`fnmatch.fnmatchcase` globs on the key after ``platoon/<run>/`` (``state/*``,
  ``agent/*/gains``; ``*`` also matches ``/``). A message is kept if it matches some
  ``--keys`` glob (or there are none) and no ``--exclude`` glob (:func:`key_selected`);
- time: ``--start S`` and ``--end E`` keep ``S <= t <= E`` in sim seconds
  (:func:`window_ns`, :func:`in_window`);
- order: each key's messages in their recorded order, the keys merged by log time, ties
  in file order (:func:`log_order`).
"""

from __future__ import annotations

import fnmatch
import heapq
import math
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, TypeVar

from platoon.protocol.errors import PlatoonError

__all__ = [
    "SelectionError",
    "in_window",
    "key_selected",
    "log_order",
    "split_topic",
    "window_ns",
]

T = TypeVar("T")


class SelectionError(PlatoonError, ValueError):
    """A bad ``--start``/``--end``; the message names the option."""


def split_topic(topic: str) -> tuple[str, str] | None:
    """``platoon/<run>/<rest>`` → ``(run, rest)``; None for anything else."""
    from platoon.protocol.keys import PREFIX

    parts = topic.split("/", 2)
    if len(parts) != 3 or parts[0] != PREFIX or not parts[1] or not parts[2]:
        return None
    return parts[1], parts[2]


def key_selected(rest: str, include: Sequence[str], exclude: Sequence[str]) -> bool:
    """True if key ``rest`` (after ``platoon/<run>/``) matches some ``include`` glob (or
    there are none) and no ``exclude`` glob."""
    if include and not any(fnmatch.fnmatchcase(rest, g) for g in include):
        return False
    return not any(fnmatch.fnmatchcase(rest, g) for g in exclude)


def window_ns(start_s: float | None, end_s: float | None) -> tuple[int | None, int | None]:
    """``--start`` and ``--end`` (sim seconds, None: unbounded) as log times in ns.

    Raises
    ------
    SelectionError
        A bound that is negative or not finite, or ``--start`` after ``--end``.
    """
    for name, value in (("--start", start_s), ("--end", end_s)):
        if value is not None and not (0 <= value < math.inf):
            raise SelectionError(
                f"{name} must be a finite number of sim seconds >= 0, got {value:g}"
            )
    if start_s is not None and end_s is not None and start_s > end_s:
        raise SelectionError(f"--start {start_s:g} is after --end {end_s:g}")
    return (
        None if start_s is None else round(start_s * 1e9),
        None if end_s is None else round(end_s * 1e9),
    )


def in_window(log_time: int, start_ns: int | None, end_ns: int | None) -> bool:
    """``start_ns <= log_time <= end_ns`` (a None bound is no bound)."""
    if start_ns is not None and log_time < start_ns:
        return False
    return end_ns is None or log_time <= end_ns


def log_order(per_key: Iterable[list[tuple[int, int, T]]]) -> Iterator[tuple[int, int, T]]:
    """Merge per-key lists of ``(log_time, file_index, item)`` by log time, ties by index.

    Each key's own list stays in recorded order even if its log times ever went back (a
    restarted publisher).
    """
    merged: Iterator[Any] = heapq.merge(*per_key, key=lambda t: (t[0], t[1]))
    return merged
