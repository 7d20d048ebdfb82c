"""``platoon view``: serve a running platoon's bus to the Foxglove app, live.

The view is one more client of the world, like the recorder, but it must not slow the
run it watches. So it subscribes only to what it shows (``state``, events, faults,
gains; the commands only while a client watches the checks; never the measurements);
each subscription is a ring buffer kept by Zenoh, which drops the oldest samples when
the view falls behind instead of pushing back on the world through ``BLOCK`` congestion
control, and costs no Python call per sample; and the main thread wakes at the scene's
rate, decoding only the newest states unless a client needs every tick. Decoding, the
scene, the checks and every Foxglove call happen on the main thread, never in a Zenoh
callback.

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

from platoon.protocol.constants import DEFAULT_FETCH_TIMEOUT_S
from platoon.protocol.discovery import fetch_scenario
from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import RunKeys, route
from platoon.protocol.scenario import Scenario
from platoon.protocol.wire import (
    CmdMsg,
    EventMsg,
    FaultMsg,
    GainsMsg,
    MeasMsg,
    ProtocolError,
    StateMsg,
    decode,
)
from platoon.tools.view import DEFAULT_VIEW_HOST, DEFAULT_VIEW_PORT

__all__ = ["ViewOptions", "ViewStats", "serve_view"]

log = logging.getLogger("platoon.view")

#: Samples each subscription's ring holds: seconds of a 32-robot run at 100 Hz, and far
#: more than arrive between two passes of the main loop at any tick rate.
BUFFER_SAMPLES = 16384
#: Most scene updates per wall second: the app renders at screen rate, and a scene at
#: every tick of a lockstep run (1000 ticks/s) would cost the view more than it shows.
SCENE_HZ = 30.0
#: Most path refreshes per wall second (paths are the largest entities).
PATH_HZ = 2.0
#: The per-robot series (pose, error, command) carry every tick while the run goes at
#: less than twice this many ticks per wall second (a realtime run at 100 Hz: every
#: tick), and every stride-th tick of a faster one (stride = ticks/s // SERIES_HZ), so
#: that a fast lockstep run's series stay near this rate: the app plots them at screen
#: rate, and each one is a message to every client. The tick rate is measured over
#: RATE_WINDOW_S.
SERIES_HZ = 100.0
RATE_WINDOW_S = 2.0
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
    fetch_timeout_s: float = DEFAULT_FETCH_TIMEOUT_S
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


class _Rings:
    """The view's subscriptions, each read from a ring buffer kept by Zenoh.

    A ring holds the newest :data:`BUFFER_SAMPLES` samples and drops the oldest when full,
    in Zenoh's own thread, without calling into Python: the view's receive path takes no
    GIL per sample and never blocks the session, however far behind the view falls. The
    main thread drains the rings with ``try_recv``. Drops show as gaps in each key's
    ``seq`` (:meth:`_View.decode` counts them).
    """

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.subs: list[tuple[str, Any]] = []

    def add(self, key: str, tag: str) -> Any:
        sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(BUFFER_SAMPLES))
        self.subs.append((tag, sub))
        return sub

    def drain(self) -> list[tuple[str, Any]]:
        out = []
        for tag, sub in self.subs:
            while (sample := sub.try_recv()) is not None:
                out.append((tag, sample))
        return out

    def close(self) -> None:
        for _, sub in self.subs:
            sub.undeclare()
        self.subs = []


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
            buf = _Rings(session)
            for key, tag in (
                (keys.events, "event"),
                (f"{keys.root}/agent/*/events", "event"),
                (keys.faults, "fault"),
                (keys.gains_all, "gains"),
            ):
                buf.add(key, tag)
            # Rare, and it ends the view: a callback that only appends and wakes the loop.
            alive_sub = session.liveliness().declare_subscriber(
                f"{keys.root}/alive/**", on_alive, history=True
            )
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
                # A client already watching the checks (--wait-client) gets the commands
                # from before tick 0.
                view.watch(buf)
                status("ready")
                view.loop(buf, alive, wake)
                # What arrived since the last pass (the run's last ticks, its stop event),
                # and what is still on its way from a replay that has just stopped.
                view.drain_tail(buf, alive)
            finally:
                alive_sub.undeclare()
                buf.close()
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
    "meas": MeasMsg,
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
        self.cmd_sub: Any = None
        self.meas_sub: Any = None
        self.state_sub: Any = None
        # Per-robot series carry every stride-th tick (1 below 2·SERIES_HZ ticks/s).
        self.stride = 1
        self.paced_at: float | None = None
        self.paced_k = -1
        self.last_seq: dict[str, int] = {}  # per key, to count what a full ring dropped

    def log_time(self, k: int) -> int:
        if self.epoch_ns is None:
            self.epoch_ns = time.time_ns() - k * self.dt_ns
        return self.epoch_ns + k * self.dt_ns

    def needs_every_state(self) -> bool:
        """A client subscribes to a channel that needs every tick (pose, error, command,
        checks); otherwise the scene needs only the newest states."""
        ch = self.ch
        if ch.checks.has_sinks():
            return True
        return any(c.has_sinks() for cs in (ch.pose, ch.errors, ch.command) for c in cs.values())

    def loop(self, buf: _Rings, alive: deque[tuple[str, bool]], wake: threading.Event) -> None:
        while not _Stop.requested and not self.world_gone:
            # Wake at the scene's rate (or at once for a liveliness change), not the bus's.
            wake.wait(max(0.0, min(POLL_S, self.next_scene - time.monotonic())))
            wake.clear()
            self.watch(buf)
            self.pace(now=time.monotonic())
            self.take_all(buf, alive, every=self.needs_every_state())
            now = time.monotonic()
            if (
                now >= self.next_scene
                and self.stats.last_k > self.scene_k
                and self.ch.scene.has_sinks()  # nobody watching: build no scene
            ):
                self.scene(paths=now >= self.next_paths)
                if now >= self.next_paths:
                    self.next_paths = now + 1.0 / PATH_HZ
            if now >= self.next_scene:
                self.next_scene = now + 1.0 / SCENE_HZ
            if now >= self.next_checks and self.ch.checks.has_sinks():
                self.checks(final=False)

    def watch(self, buf: _Rings) -> None:
        """Subscribe to the states once a client subscribes to any channel, and to the
        commands and measurements once one watches the checks.

        Unwatched, the view takes no per-tick traffic at all: the world routes nothing to
        it. The checks compute every command again from the measurement it answers (law
        conformance) and compare each measurement with the truth (the sensors); commands
        and measurements are the express control traffic the world routes on its
        critical path, so the view asks for them only then (docs/view.md, "Cost").
        """
        if self.state_sub is None and self.ch.watched():
            self.state_sub = buf.add(f"{self.keys.root}/state/*", "state")
        if self.cmd_sub is None and self.ch.checks.has_sinks():
            self.cmd_sub = buf.add(self.keys.cmd_all, "cmd")
            self.meas_sub = buf.add(self.keys.meas_all, "meas")

    def pace(self, now: float) -> None:
        """Update the tick rate seen, and the stride of the per-robot series from it."""
        if self.paced_at is not None and now > self.paced_at + RATE_WINDOW_S:
            rate = (self.stats.last_k - self.paced_k) / (now - self.paced_at)
            self.stride = max(1, int(rate // SERIES_HZ))
            self.paced_at, self.paced_k = now, self.stats.last_k
        elif self.paced_at is None and self.stats.last_k >= 0:
            self.paced_at, self.paced_k = now, self.stats.last_k

    def take_all(self, buf: _Rings, alive: deque[tuple[str, bool]], *, every: bool = True) -> int:
        """Handle the buffered samples and liveliness changes; return how many.

        With ``every`` false only the newest states are decoded: those of the newest tick
        every robot has in the batch, else each robot's last one.
        """
        items = buf.drain()
        if every:
            for tag, sample in items:
                self.take(tag, sample)
        else:
            states = [item for item in items if item[0] == "state"]
            for tag, sample in items:
                if tag != "state":
                    self.take(tag, sample)
            self.take_newest(states[-2 * len(self.platoon.robots) :])
            # Skipped on purpose, not lost: the next gap counts from the newest.
            self.last_seq.clear()
        n = len(items) + len(alive)
        while alive:
            self.liveliness(*alive.popleft())
        return n

    def drain_tail(self, buf: _Rings, alive: deque[tuple[str, bool]]) -> None:
        """Take samples until none came for :data:`QUIET_S` (at most :data:`TAIL_S`)."""
        end = time.monotonic() + TAIL_S
        every = self.needs_every_state()
        self.take_all(buf, alive, every=every)
        while time.monotonic() < end:
            time.sleep(QUIET_S)  # a ring has no wake-up: look again after the quiet time
            if not self.take_all(buf, alive, every=every):
                return

    def scene(self, *, paths: bool) -> None:
        k = self.stats.last_k
        self.ch.scene.log(
            self.ch.scene_update(self.platoon, self.log_time(k), paths=paths),
            log_time=self.log_time(k),
        )
        self.stats.scenes += 1
        self.scene_k = k

    def decode(self, tag: str, sample: Any) -> tuple[str | None, Any] | None:
        """``(robot of the key, message)``, or None (counted) for what does not decode."""
        key = str(sample.key_expr)
        where = route(key, self.run)
        if where is None:
            return None
        try:
            msg = decode(_TYPES[tag], sample.payload.to_bytes(), run=self.run, robot=where.robot)
        except ProtocolError as exc:
            self.stats.undecodable += 1
            log.debug("undecodable %s: %s", key, exc)
            return None
        prev = self.last_seq.get(key)
        if prev is not None and msg.seq > prev + 1:
            self.stats.dropped += msg.seq - prev - 1  # pushed out of a full ring
        self.last_seq[key] = msg.seq
        return where.robot, msg

    def take_newest(self, samples: list[tuple[str, Any]]) -> None:
        got = [d for d in (self.decode(tag, s) for tag, s in samples) if d is not None]
        states = [m for _, m in got if isinstance(m, StateMsg) and m.robot in self.platoon.robots]
        ticks = {m.k for m in states}
        n = len(self.platoon.robots)
        whole = [k for k in ticks if sum(1 for m in states if m.k == k) >= n]
        if whole:
            states = [m for m in states if m.k == max(whole)]
        for msg in states:
            self.state(msg, keep=False)

    def take(self, tag: str, sample: Any) -> None:
        got = self.decode(tag, sample)
        if got is None:
            return
        robot, msg = got
        if isinstance(msg, StateMsg):
            if msg.robot in self.platoon.robots:
                self.state(msg, keep=True)
            return
        if isinstance(msg, EventMsg):
            source = "world" if robot is None else f"agent {robot}"
            self.ch.event(msg, self.log_time(msg.k), source)
        elif isinstance(msg, FaultMsg):
            self.ch.fault(msg, self.log_time(msg.k))
        self.msgs.add(msg, robot)

    def state(self, msg: StateMsg, *, keep: bool) -> None:
        """Show one robot's state; ``keep`` it for the checks (every state is needed)."""
        self.stats.states += 1
        self.stats.last_k = max(self.stats.last_k, msg.k)
        t = self.log_time(msg.k)
        series = msg.k % self.stride == 0
        if series:
            self.ch.robot(msg, t)
        for r in self.platoon.update(msg):
            if series:
                self.ch.error(r, t)
        if keep:
            self.msgs.add(msg, msg.robot)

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
        """The view received the whole run: the world ended it, nothing was dropped, every
        robot's state of every tick arrived, and so did its first command (``seq`` 0: the
        view asked for the commands in time; no gap after it, or ``dropped`` counts it)."""
        if not self.world_gone or self.stats.dropped:
            return False
        want = set(range(self.scenario.ticks + 1))
        states = all(
            {s.k for s in self.msgs.states.get(r, [])} >= want for r in self.platoon.robots
        )
        # A later subscription would miss the agent's first command, seq 0. Not "the command
        # of tick 0": in realtime an agent that finds tick 1's measurement already queued
        # answers only that one, and never sends a command for tick 0.
        cmds = all(any(c.seq == 0 for c in self.msgs.cmds.get(r, [])) for r in self.platoon.robots)
        return states and cmds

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
