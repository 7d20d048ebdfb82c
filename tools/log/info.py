"""``platoon info``: what a session log holds, like ``ros2 bag info`` and ``mcap info``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.table import Table

from platoon.tools.console import wide_console
from platoon.tools.log.reader import open_log
from platoon.tools.log.session import event_counts, load_run

__all__ = ["describe", "print_info"]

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
    expected = rec.scenario.ticks * rec.scenario.sim.dt
    last_tick = max((s.k for states in rec.states.values() for s in states), default=None)
    salvage = None
    if not log.complete:
        salvage = {
            "bytes_read": log.salvaged_bytes,
            "bytes_in_file": log.file_bytes,
            "bytes_lost": log.file_bytes - log.salvaged_bytes,
            "last_tick": last_tick,
            "sim_time_recorded_s": None if last_tick is None else last_tick * rec.scenario.sim.dt,
            "sim_time_missing_s": None
            if last_tick is None
            else expected - last_tick * rec.scenario.sim.dt,
        }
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
        "salvaged": salvage,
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
    status = (
        "complete"
        if info["complete"]
        else "[yellow]SALVAGED[/] (the recorder did not finish the file)"
    )
    console.print(f"[bold]{info['file']}[/]: {status}")
    console.print(
        f"run {info['run']}  scenario {info['scenario']}  seed {info['seed']}  "
        f"dt {info['dt']:g} s  robots {', '.join(info['robots'])}"
    )
    console.print(
        f"duration {info['duration_s']:.3f} s of {info['scenario_duration_s']:.3f} s  "
        f"messages {info['messages']}  sequence gaps {info['total_gaps']}",
        highlight=False,
    )
    if info["salvaged"]:
        s = info["salvaged"]
        console.print(
            f"[yellow]salvaged[/]: read {s['bytes_read']} of {s['bytes_in_file']} bytes "
            f"({s['bytes_lost']} lost in an unfinished chunk); last tick {s['last_tick']} "
            f"= {s['sim_time_recorded_s']} s; {s['sim_time_missing_s']} s of the run missing",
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
