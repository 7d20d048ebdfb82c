"""``platoon cat``: the decoded messages of a session log, one per line.

Like ``mcap cat --json`` and ``ros2 topic echo``, for the msgpack logs of ``platoon record``:

- selection and order are ``platoon replay``'s (:mod:`platoon.tools.log.selection`): key
  globs on the key after ``platoon/<run>/``, a sim-time window, each key's messages in
  recorded order merged by log time (ties in file order); unlike the replay, the
  recorder's liveliness records (``alive/...``) are messages too;
- a payload decodes as ``platoon export`` decodes it (the validating decoder of its key,
  :meth:`platoon.tools.log.export.Source.decode`); one that does not is a line of its own
  with the reason, and is counted;
- a salvaged file (a recorder killed) is read as far as
  :func:`platoon.tools.log.reader.open_log` salvages it.

Two line formats: :func:`human_line` (log time in s, key, the fields) and
:func:`json_line` (one strict JSON object: ``log_time_ns``, ``publish_time_ns``, ``key``,
``type``, ``message``; or ``error`` and ``data_hex`` for a payload that does not decode).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Final

from platoon.protocol.keys import RunKeys, route
from platoon.tools.console import json_safe
from platoon.tools.log.export import Source
from platoon.tools.log.reader import LoggedMessage
from platoon.tools.log.selection import in_window, key_selected, log_order, split_topic

__all__ = ["CatLine", "cat_lines", "human_line", "json_line", "select"]

#: Header fields the human line leaves out: the key already says them.
_IMPLIED: Final[frozenset[str]] = frozenset({"schema", "type", "run"})


@dataclass(frozen=True, slots=True)
class CatLine:
    """One printed line, and whether its message decoded."""

    text: str
    decoded: bool


def select(
    src: Source,
    *,
    include: Sequence[str] = (),
    exclude: Sequence[str] = (),
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> list[LoggedMessage]:
    """The messages of ``src`` that ``platoon cat`` prints, in log order.

    A topic outside ``platoon/<run>/`` (not written by ``platoon record``) is matched as a
    whole against the globs.
    """
    per_key: dict[str, list[tuple[int, int, LoggedMessage]]] = {}
    for index, msg in enumerate(src.log.messages):
        split = split_topic(msg.topic)
        rest = msg.topic if split is None else split[1]
        if in_window(msg.log_time, start_ns, end_ns) and key_selected(rest, include, exclude):
            per_key.setdefault(msg.topic, []).append((msg.log_time, index, msg))
    return [msg for _, _, msg in log_order(per_key.values())]


def _text(v: Any) -> str:
    """A field value, compact: floats to 6 significant digits, strings bare if unambiguous."""
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else "null"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        bare = v and not any(c.isspace() or c in '="[]{},' for c in v)
        return v if bare else json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_text(x) for x in v) + "]"
    return json.dumps(json_safe(v), ensure_ascii=False, separators=(",", ":"), allow_nan=False)


def human_line(msg: LoggedMessage, key: str, decoded: dict[str, Any] | str) -> str:
    """``<log time s> <key> <field>=<value> ...``, or ``... UNDECODABLE: <reason>``."""
    head = f"{msg.log_time / 1e9:.3f} {key}"
    if isinstance(decoded, str):
        return f"{head} UNDECODABLE: {decoded}"
    fields = " ".join(f"{k}={_text(v)}" for k, v in decoded.items() if k not in _IMPLIED)
    return f"{head} {fields}"


def json_line(msg: LoggedMessage, decoded: dict[str, Any] | str) -> str:
    """One strict JSON object (non-finite floats become null)."""
    obj: dict[str, Any] = {
        "log_time_ns": msg.log_time,
        "publish_time_ns": msg.publish_time,
        "key": msg.topic,
    }
    if isinstance(decoded, str):
        obj.update(type=None, error=decoded, data_hex=msg.data.hex())
    else:
        obj.update(type=decoded.get("type"), message=decoded)
    return json.dumps(json_safe(obj), ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def cat_lines(
    src: Source, messages: Sequence[LoggedMessage], *, as_json: bool
) -> Iterator[CatLine]:
    """The line of each message, decoded one at a time (so ``--limit`` stops early)."""
    prefix = f"{RunKeys(src.run).root}/"
    for msg in messages:
        decoded = src.decode(msg, route(msg.topic, src.run))
        ok = not isinstance(decoded, str)
        if as_json:
            yield CatLine(json_line(msg, decoded), ok)
        else:
            yield CatLine(human_line(msg, msg.topic.removeprefix(prefix), decoded), ok)
