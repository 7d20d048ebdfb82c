"""``platoon info``: what a session log holds, like ``ros2 bag info`` and ``mcap info``.

A file without a summary is either still being written (a recorder still running) or
salvaged (its recorder was killed): :func:`file_state` tells them apart after reading it.
It is being written if a writer holds its lock (:mod:`platoon.tools.log.writelock`: the
recorder holds it until it closes the file, and the kernel drops it when the recorder
dies), or if the file grew while it was read (a writer that takes no lock). Then the
bytes past the last complete record are not yet read rather than lost, and the sim time
after the last tick is still to come rather than missing. No count is ever negative.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Final

from rich.table import Table

from platoon.tools.console import wide_console
from platoon.tools.log import writelock
from platoon.tools.log.reader import LogFile, open_log
from platoon.tools.log.recover import METADATA_RECOVER
from platoon.tools.log.session import event_counts, load_run

__all__ = [
    "STATE_BEING_WRITTEN",
    "STATE_COMPLETE",
    "STATE_SALVAGED",
    "describe",
    "file_state",
    "print_info",
]

#: The three states of a log file (``info --json`` ``state``).
STATE_COMPLETE: Final[str] = "complete"
STATE_BEING_WRITTEN: Final[str] = "being written"
STATE_SALVAGED: Final[str] = "salvaged"


def file_state(log: LogFile) -> dict[str, Any]:
    """Whether ``log`` is complete, being written or salvaged, and the bytes read.

    Returns
    -------
    dict
        ``state`` (one of the ``STATE_*``); ``bytes_read`` (up to the last complete
        record); ``bytes_in_file`` (now; never less than ``bytes_read``); ``bytes_unread``
        (their difference: lost in a salvaged file, not yet read in one being written);
        ``writer_lock`` (a writer holds the file's lock; None: cannot tell) and ``grew``
        (the file grew while it was read).
    """
    if log.complete:
        return {
            "state": STATE_COMPLETE,
            "bytes_read": log.file_bytes,
            "bytes_in_file": log.file_bytes,
            "bytes_unread": 0,
            "writer_lock": False,
            "grew": False,
        }
    locked = writelock.held(log.path)
    size = log.file_bytes
    try:
        size = log.path.stat().st_size
    except OSError:
        pass  # removed since it was read: what was read is all there is
    # The reader may have read past the size it saw first: the file grew meanwhile.
    grew = size > log.file_bytes or log.salvaged_bytes > log.file_bytes
    in_file = max(size, log.file_bytes, log.salvaged_bytes)
    return {
        "state": STATE_BEING_WRITTEN if locked or grew else STATE_SALVAGED,
        "bytes_read": log.salvaged_bytes,
        "bytes_in_file": in_file,
        "bytes_unread": in_file - log.salvaged_bytes,
        "writer_lock": locked,
        "grew": grew,
    }


#: Event kinds listed one by one in ``info`` (the rest are only counted).
_LISTED_EVENTS = (
    "start",
    "stop",
    "deadline_miss",
    "agent_lost",
    "agent_joined",
    "agent_responsive",
    "policy",
    "recorder_lost",
    "fault",
    "rejected",
)


def describe(path: Path) -> dict[str, Any]:
    """Everything ``info`` shows, as a JSON-friendly dict."""
    log = open_log(path)
    rec = load_run(log)
    span = rec.span_s
    channels = []
    for topic in sorted(rec.channels):
        c = rec.channels[topic]
        channels.append(
            {
                "topic": topic,
                "count": c.count,
                "rate_hz": c.rate_hz(span),
                "first_s": None if c.first_ns is None else c.first_ns / 1e9,
                "last_s": None if c.last_ns is None else c.last_ns / 1e9,
                "gaps": c.gaps,
                "publisher_epochs": c.epochs,
                "undecodable": c.undecodable,
            }
        )
    meta = log.run
    dt = rec.scenario.sim.dt
    ticks = rec.scenario.ticks
    expected = ticks * dt
    last_tick = max((s.k for states in rec.states.values() for s in states), default=None)
    state = file_state(log)
    salvage = None
    if not log.complete:
        # In whole ticks, so float rounding cannot make a "missing" time negative.
        missing = None if last_tick is None else max(0, ticks - last_tick)
        salvage = {
            **{k: v for k, v in state.items() if k != "state"},
            "last_tick": last_tick,
            "sim_time_recorded_s": None if last_tick is None else last_tick * dt,
            "ticks_missing": missing,
            "sim_time_missing_s": None if missing is None else missing * dt,
        }
    recovered = log.metadata.get(METADATA_RECOVER)
    events = [
        {
            "k": e.k,
            "t": e.k * rec.scenario.sim.dt,
            "kind": e.kind,
            "robot": e.robot,
            "detail": e.detail,
        }
        for e in rec.events
        if e.kind in _LISTED_EVENTS
    ]
    return {
        "file": str(path),
        "complete": log.complete,
        "state": state["state"],
        "salvaged": salvage,
        "recovered": None
        if recovered is None
        else {k: json.loads(v) for k, v in recovered.items()},
        "run": rec.run,
        "scenario": rec.scenario.name,
        "seed": rec.scenario.sim.seed,
        "noise_free": bool(meta.get("noise_free")),
        "dt": rec.scenario.sim.dt,
        "robots": [r.id for r in rec.scenario.robots],
        "duration_s": span,
        "scenario_duration_s": expected,
        "messages": len(log.messages),
        "total_gaps": sum(c.gaps for c in rec.channels.values()),
        "channels": channels,
        "event_counts": event_counts(rec),
        "events": events,
        "liveliness": rec.liveliness,
        "recorder": log.recorder,
        "versions": meta.get("versions"),
    }


def print_info(info: dict[str, Any]) -> None:
    """Human-readable ``info``."""
    console = wide_console()
    s = info["salvaged"]
    if info["state"] == STATE_COMPLETE:
        status = "complete"
    elif info["state"] == STATE_BEING_WRITTEN:
        why = "a recorder holds its lock" if s["writer_lock"] else "it grew while being read"
        status = f"[yellow]BEING WRITTEN[/] (no summary yet: {why})"
    else:
        status = "[yellow]SALVAGED[/] (no summary: the recorder did not finish the file)"
    console.print(f"[bold]{info['file']}[/]: {status}", highlight=False)
    console.print(
        f"run {info['run']}  scenario {info['scenario']}  seed {info['seed']}  "
        f"dt {info['dt']:g} s  robots {', '.join(info['robots'])}"
    )
    console.print(
        f"duration {info['duration_s']:.3f} s of {info['scenario_duration_s']:.3f} s  "
        f"messages {info['messages']}  sequence gaps {info['total_gaps']}",
        highlight=False,
    )
    if s:
        last = (
            "no state message"
            if s["last_tick"] is None
            else f"last tick {s['last_tick']} = {s['sim_time_recorded_s']:.3f} s"
        )
        if info["state"] == STATE_BEING_WRITTEN:
            line = (
                f"[yellow]so far[/]: read {s['bytes_read']} bytes ({s['bytes_unread']} more "
                f"in the file now, not read); {last}"
            )
            if s["ticks_missing"] is not None:
                line += f"; {s['sim_time_missing_s']:.3f} s of the run still to come"
        else:
            line = (
                f"[yellow]salvaged[/]: read {s['bytes_read']} of {s['bytes_in_file']} bytes "
                f"({s['bytes_unread']} after the last complete record, lost); {last}"
            )
            if s["ticks_missing"] is not None:
                line += f"; {s['sim_time_missing_s']:.3f} s of the run missing"
        console.print(line, highlight=False)
    if info["recovered"]:
        r = info["recovered"]
        lost = r.get("messages_lost")
        count = f"an unknown number (at least {r.get('messages_lost_at_least')})"
        console.print(
            f"recovered by platoon recover from {r.get('source')}: "
            f"{count if lost is None else lost} messages lost",
            highlight=False,
        )
    root = f"platoon/{info['run']}/"
    table = Table(title=f"channels (keys under {root})")
    for col in ("key", "count", "rate (1/sim s)", "first s", "last s", "gaps", "undecodable"):
        table.add_column(col)

    for c in info["channels"]:
        rate = "—" if c["rate_hz"] is None else f"{c['rate_hz']:.2f}"
        table.add_row(
            c["topic"].removeprefix(root),
            str(c["count"]),
            rate,
            f"{c['first_s']:.2f}",
            f"{c['last_s']:.2f}",
            str(c["gaps"]),
            str(c["undecodable"]),
        )
    console.print(table)
    if info["liveliness"]:
        table = Table(title="liveliness")
        for col in ("t (s)", "token", "change"):
            table.add_column(col)
        for ev in info["liveliness"]:
            table.add_row(
                f"{ev['t']:.2f}", ev["key"].removeprefix(root), "up" if ev["alive"] else "down"
            )

        console.print(table)
    if info["events"]:
        counts = ", ".join(f"{k}: {v}" for k, v in sorted(info["event_counts"].items()))
        table = Table(title=f"events ({counts})")

        for col in ("t (s)", "k", "kind", "robot", "detail"):
            table.add_column(col)
        for ev in info["events"]:
            table.add_row(
                f"{ev['t']:.2f}", str(ev["k"]), ev["kind"], ev["robot"] or "", ev["detail"]
            )
        console.print(table)
