"""``platoon view``: serve a running platoon's bus to the Foxglove app, live.

The view is one more client of the world, like the recorder, but it must never slow the
run it watches. So it subscribes only to what it shows and checks (``state``, ``cmd``,
events, faults, gains: not the measurements), and its subscribers hand samples
to bounded drop-oldest buffers: when the view falls behind it drops the oldest samples
(and counts them) instead of pushing back on the world through Zenoh's ``BLOCK``
congestion control. Decoding, the scene, the checks and every Foxglove call happen on
the main thread, never in a Zenoh callback.

Time: every message's log time is the wall clock at which the view saw tick 0 plus the
sim time of its tick, so the app's timeline reads in sim seconds from a real date.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType
from typing import Any

import zenoh

from platoon.protocol.discovery import fetch_scenario
from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import RunKeys, route
from platoon.protocol.scenario import Scenario
from platoon.protocol.wire import (
    CmdMsg,
    EventMsg,
    FaultMsg,
    GainsMsg,
    ProtocolError,
    StateMsg,
    decode,
)
from platoon.tools.view import DEFAULT_VIEW_HOST, DEFAULT_VIEW_PORT

__all__ = ["ViewOptions", "ViewStats", "serve_view"]

log = logging.getLogger("platoon.view")

#: Samples each drop-oldest buffer holds: a few seconds of a 32-robot run at 100 Hz.
BUFFER_SAMPLES = 16384
#: Most scene updates per wall second: the app renders at screen rate, and a scene at
#: every tick of a lockstep run (1000 ticks/s) would cost the view more than it shows.
SCENE_HZ = 30.0
#: Most path refreshes per wall second (paths are the largest entities).
PATH_HZ = 2.0
#: Shortest wall time between two evaluations of the checks; an evaluation that took
#: ``d`` seconds waits at least ``CHECKS_BUDGET * d`` before the next, so the checks
#: never take more than 1/CHECKS_BUDGET of the view's time.
CHECKS_PERIOD_S = 1.0
CHECKS_BUDGET = 10.0
#: Longest wait of the main loop, s: how soon a signal or the run's end is noticed.
POLL_S = 0.1
#: At the end, samples are taken until none came for QUIET_S, for at most TAIL_S: what
#: is still on its way (loopback delivers in well under a millisecond) is not lost.
QUIET_S = 0.2
TAIL_S = 2.0


class ViewError(PlatoonError, RuntimeError):
    """The view could not start (its port is taken, no world answered)."""


@dataclass(frozen=True)
class ViewOptions:
    """How the view runs.

    Attributes
    ----------
    run : str
        Run id to watch.
    host, port : str, int
        Where the Foxglove WebSocket server listens (port 0: any free port).
    scenario : Scenario or None
        The run's scenario (a replay passes the log's: it has no world); None asks the
        world for it. With it, the channels exist before the view joins the bus.
    fetch_timeout_s : float
        Wall seconds to wait for the world's scenario.
    wait_client : bool
        Wait until a Foxglove client subscribes to a channel, then print ``watched``
        (``--wait-client``: a launcher or a replay starts only then). With ``scenario``
        the wait comes before the view joins the bus, else once it has the scenario.
    """

    run: str
    host: str = DEFAULT_VIEW_HOST
    port: int = DEFAULT_VIEW_PORT
    scenario: Scenario | None = None
    fetch_timeout_s: float = 30.0
    wait_client: bool = False


@dataclass
class ViewStats:
    """What the view received and showed."""

    states: int = 0
    dropped: int = 0
    undecodable: int = 0
    scenes: int = 0
    checks: int = 0
    last_k: int = -1

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class _DropOldest:
    """A Zenoh callback target that keeps the newest samples and counts the others.

    The callback only appends under a lock held for a few instructions and sets an event:
    no Zenoh call, no decoding, and it never waits for the main thread.
    """

    def __init__(self, wake: threading.Event, capacity: int = BUFFER_SAMPLES) -> None:
        self.items: deque[tuple[str, Any]] = deque()
        self.capacity = capacity
        self.wake = wake
        self.dropped = 0
        self.lock = threading.Lock()

    def sink(self, tag: str) -> Callable[[Any], None]:
        def callback(sample: Any) -> None:
            with self.lock:
                if len(self.items) >= self.capacity:
                    self.items.popleft()
                    self.dropped += 1
                self.items.append((tag, sample))
            self.wake.set()

        return callback

    def drain(self) -> deque[tuple[str, Any]]:
        with self.lock:
            out, self.items = self.items, deque()
        return out


class _Watched:
    """A Foxglove server listener that sets ``event`` when a client subscribes.

    Called on the server's own thread: it only sets the event.
    """

    def __init__(self, event: threading.Event) -> None:
        self.event = event

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.event.set()


class _Stop:
    requested = False

    @classmethod
    def handler(cls, signum: int, frame: FrameType | None) -> None:
        cls.requested = True


def serve_view(
    conf: zenoh.Config,
    opts: ViewOptions,
    status: Callable[[str], None] = lambda line: None,
) -> ViewStats:
    """Serve run ``opts.run`` to Foxglove clients until its world leaves (or a signal).

    ``status`` gets ``serving ws://HOST:PORT`` once the server listens, ``ready`` once
    the view is subscribed and has the scenario, and ``finished`` at the end.

    Raises
    ------
    ViewError
        The WebSocket server could not start.
    platoon.protocol.discovery.NoWorld
        No world of the run served its scenario within ``opts.fetch_timeout_s``.
    """
    import foxglove

    keys = RunKeys(opts.run)
    _Stop.requested = False
    wake = threading.Event()
    buf = _DropOldest(wake)
    alive: deque[tuple[str, bool]] = deque()

    def on_alive(sample: Any) -> None:
        alive.append((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
        wake.set()

    context = foxglove.Context()
    watched = threading.Event()
    try:
        # The server first: a taken port fails at once, before any bus traffic.
        server = foxglove.start_server(
            name=f"platoon {opts.run}",
            host=opts.host,
            port=opts.port,
            context=context,
            server_listener=_Watched(watched),
        )
    except RuntimeError as exc:  # the binding's error for a port in use
        raise ViewError(f"cannot serve ws://{opts.host}:{opts.port}: {exc}") from None
    previous: dict[int, Any] = {}
    try:
        status(f"serving ws://{opts.host}:{server.port}")

        def await_client() -> None:
            # Ctrl-C here is a KeyboardInterrupt, as it is during the fetch below.
            while not watched.wait(POLL_S):
                pass
            status("watched")

        view = None
        if opts.scenario is not None:
            view = _View(keys, opts.scenario, context)
            if opts.wait_client:
                # Before the bus: a launcher starts the world only after this line, so the
                # world's start-up clock does not run while a person opens the app.
                await_client()
        with zenoh.open(conf) as session:
            subs = [
                session.declare_subscriber(f"{keys.root}/state/*", buf.sink("state")),
                # The checks need each applied command's feedback part (u_fb).
                session.declare_subscriber(keys.cmd_all, buf.sink("cmd")),
                session.declare_subscriber(keys.events, buf.sink("event")),
                session.declare_subscriber(f"{keys.root}/agent/*/events", buf.sink("event")),
                session.declare_subscriber(keys.faults, buf.sink("fault")),
                session.declare_subscriber(keys.gains_all, buf.sink("gains")),
                session.liveliness().declare_subscriber(
                    f"{keys.root}/alive/**", on_alive, history=True
                ),
            ]
            try:
                if view is None:
                    _, scenario = fetch_scenario(session, opts.run, opts.fetch_timeout_s)
                    view = _View(keys, scenario, context)
                    if opts.wait_client:
                        await_client()
                # From here SIGINT/SIGTERM only end the loop, so the last scene and checks
                # go out.
                for sig in (signal.SIGINT, signal.SIGTERM):
                    previous[sig] = signal.signal(sig, _Stop.handler)
                status("ready")
                view.loop(buf, alive, wake)
                # What arrived since the last pass (the run's last ticks, its stop event),
                # and what is still on its way from a replay that has just stopped.
                view.drain_tail(buf, alive, wake)
            finally:
                for sub in subs:
                    sub.undeclare()
            view.finish()
            status("finished")
            return view.stats
    finally:
        server.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


_TYPES: dict[str, type] = {
    "state": StateMsg,
    "cmd": CmdMsg,
    "event": EventMsg,
    "fault": FaultMsg,
    "gains": GainsMsg,
}


class _View:
    """The view of one run: its channels in Foxglove ``context``, the platoon it shows,
    and the messages its checks are computed from."""

    def __init__(self, keys: RunKeys, scenario: Scenario, context: Any) -> None:
        from platoon.tools.log.session import RunMessages
        from platoon.tools.view.channels import ViewChannels
        from platoon.tools.view.scene import Platoon

        self.keys = keys
        self.run = keys.run
        self.scenario = scenario
        self.ch = ViewChannels(context, scenario)
        self.platoon = Platoon(scenario)
        self.msgs = RunMessages(run=keys.run, scenario=scenario, keys=keys)
        self.stats = ViewStats()
        self.dt_ns = round(scenario.sim.dt * 1e9)
        self.epoch_ns: int | None = None
        self.world_seen = False
        self.world_gone = False
        self.next_scene = 0.0
        self.next_paths = 0.0
        self.next_checks = 0.0
        self.scene_k = -1

    def log_time(self, k: int) -> int:
        if self.epoch_ns is None:
            self.epoch_ns = time.time_ns() - k * self.dt_ns
        return self.epoch_ns + k * self.dt_ns

    def loop(self, buf: _DropOldest, alive: deque[tuple[str, bool]], wake: threading.Event) -> None:
        while not _Stop.requested and not self.world_gone:
            wake.wait(POLL_S)
            wake.clear()
            self.take_all(buf, alive)
            now = time.monotonic()
            if now >= self.next_scene and self.stats.last_k > self.scene_k:
                self.scene(paths=now >= self.next_paths)
                self.next_scene = now + 1.0 / SCENE_HZ
                if now >= self.next_paths:
                    self.next_paths = now + 1.0 / PATH_HZ
            if now >= self.next_checks and self.ch.checks.has_sinks():
                self.checks(final=False)

    def take_all(self, buf: _DropOldest, alive: deque[tuple[str, bool]]) -> int:
        """Handle every buffered sample and liveliness change; return how many."""
        items = buf.drain()
        for tag, sample in items:
            self.take(tag, sample)
        self.stats.dropped = buf.dropped
        n = len(items) + len(alive)
        while alive:
            self.liveliness(*alive.popleft())
        return n

    def drain_tail(
        self, buf: _DropOldest, alive: deque[tuple[str, bool]], wake: threading.Event
    ) -> None:
        """Take samples until none came for :data:`QUIET_S` (at most :data:`TAIL_S`)."""
        end = time.monotonic() + TAIL_S
        self.take_all(buf, alive)
        while time.monotonic() < end:
            wake.wait(QUIET_S)
            wake.clear()
            if not self.take_all(buf, alive):
                return

    def scene(self, *, paths: bool) -> None:
        k = self.stats.last_k
        self.ch.scene.log(
            self.ch.scene_update(self.platoon, self.log_time(k), paths=paths),
            log_time=self.log_time(k),
        )
        self.stats.scenes += 1
        self.scene_k = k

    def take(self, tag: str, sample: Any) -> None:
        key = str(sample.key_expr)
        where = route(key, self.run)
        if where is None:
            return
        cls = _TYPES[tag]
        try:
            msg = decode(cls, sample.payload.to_bytes(), run=self.run, robot=where.robot)
        except ProtocolError as exc:
            self.stats.undecodable += 1
            log.debug("undecodable %s: %s", key, exc)
            return
        if isinstance(msg, StateMsg):
            if msg.robot not in self.platoon.robots:
                return
            self.stats.states += 1
            self.stats.last_k = max(self.stats.last_k, msg.k)
            t = self.log_time(msg.k)
            self.ch.robot(msg, t)
            for r in self.platoon.update(msg):
                self.ch.error(r, t)
            self.msgs.add(msg, where.robot)
        elif isinstance(msg, EventMsg):
            source = "world" if where.robot is None else f"agent {where.robot}"
            self.ch.event(msg, self.log_time(msg.k), source)
            self.msgs.add(msg, where.robot)
        elif isinstance(msg, FaultMsg):
            self.ch.fault(msg, self.log_time(msg.k))
            self.msgs.add(msg, where.robot)
        else:
            self.msgs.add(msg, where.robot)

    def liveliness(self, key: str, up: bool) -> None:
        what = key.removeprefix(f"{self.keys.root}/alive/")
        t = self.log_time(max(self.stats.last_k, 0))
        self.ch.note(f"{what} {'up' if up else 'gone'}", t, warning=not up)
        if key == self.keys.alive_world:
            if up:
                self.world_seen = True
            elif self.world_seen:
                self.world_gone = True

    def complete(self) -> bool:
        """The view received the whole run: the world ended it, nothing was dropped, and
        every robot's state of every tick arrived."""
        if not self.world_gone or self.stats.dropped:
            return False
        want = set(range(self.scenario.ticks + 1))
        return all({s.k for s in self.msgs.states.get(r, [])} >= want for r in self.platoon.robots)

    def checks(self, *, final: bool) -> None:
        from platoon.tools.log.check import summarise_messages

        if self.stats.last_k < 0:
            return
        t0 = time.perf_counter()
        summary = summarise_messages(self.msgs, mode="live")
        k = self.stats.last_k
        self.ch.publish_checks(summary, k, self.log_time(k), final=final, complete=self.complete())
        self.stats.checks += 1
        spent = time.perf_counter() - t0
        self.next_checks = time.monotonic() + max(CHECKS_PERIOD_S, CHECKS_BUDGET * spent)

    def finish(self) -> None:
        """The last scene (with paths) and, for a watcher, the final checks."""
        if self.stats.last_k >= 0:
            self.scene(paths=True)
            if self.ch.checks.has_sinks():
                self.checks(final=True)
        if self.stats.dropped:
            log.warning("dropped %d samples it could not keep up with", self.stats.dropped)
