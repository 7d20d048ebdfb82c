"""32 robots across hosts: the world on one host, the agents on four, on one machine.

The hosts are Linux network namespaces joined in a star (:class:`Star`):

- the *world's host* holds a Linux bridge with the world's address;
- each of the :data:`AGENT_HOSTS` *agent hosts* is joined to the bridge by a veth pair:
  one end in the agent host with its own address, the other enslaved to the bridge;
- every link is rate-limited in both directions by a token bucket (``tbf``) at
  :data:`RATE_MBIT`: on the agent end's egress (agent → world) and on the bridge end's
  egress (world → agent), like a full-duplex link of that rate per host. This kernel has
  no ``netem``, so there is no propagation delay, no jitter and no loss on the links.

:func:`run_star` runs a scenario over it the way a user would by hand: ``platoon world``
in the world's host listening on the bridge's address, and in each agent host one
``platoon agent --robot A --robot B …`` command that forks one agent process per robot
(:func:`platoon.tools.launch.template.fork_each`) and fetches the scenario from the world.

Used by ``platoon bench``'s ``hosts`` figure (:mod:`platoon.tools.bench.runner`) and by
``tests/test_hosts32.py``. Needs root, ``ip`` and ``tc``; callers skip with the reason
:func:`unavailable_reason` gives when they are missing.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any, Final, cast

from platoon.tools.bench import BenchError
from platoon.tools.bench.chain import chain_scenario, platoon_argv
from platoon.tools.launch.children import DIE_WITH_PARENT_ENV, STOP_GRACE_S

if TYPE_CHECKING:
    from platoon.protocol.trajectory import Trajectory

__all__ = [
    "AGENT_HOSTS",
    "BURST_BYTES",
    "COMPARED",
    "LATENCY_MS",
    "RATE_MBIT",
    "ROBOTS",
    "TICK_S",
    "Star",
    "StarRun",
    "bit_identical",
    "hosts_scenario",
    "run_star",
    "unavailable_reason",
]

#: Agent hosts (network namespaces), each running one ``platoon agent`` command.
AGENT_HOSTS: Final[int] = 4
#: Robots of the chain, split in equal blocks over the agent hosts (8 each).
ROBOTS: Final[int] = 32
#: The chain's time step: 50 Hz.
TICK_S: Final[float] = 0.02

#: Each link's rate in each direction, Mbit/s: a switched Fast Ethernet port, or a good
#: wireless link.
RATE_MBIT: Final[int] = 100
#: The token bucket's depth, bytes: what a link may send at once at full speed. At least
#: rate / HZ (50 kB at 100 Mbit/s with HZ = 250, the development machine's kernel), as
#: tc-tbf(8) asks, and one 64 KiB TCP segmentation-offload packet of a veth, so that tbf
#: need not cut it.
BURST_BYTES: Final[int] = 64 * 1024
#: The longest a packet may wait in the bucket's queue before it is dropped, ms: one tick
#: at 50 Hz (a command that late is already a deadline miss). It sizes the queue at
#: rate × latency + burst bytes (about 315 kB).
LATENCY_MS: Final[int] = 20

#: The hosts' addresses, ``10.232.<n>.<host>/24`` with ``n`` drawn per star. They exist
#: only inside the star's namespaces; drawing ``n`` keeps two stars' addresses apart in
#: the logs as well.
_SUBNET: Final[str] = "10.232.{n}.{host}"
#: The world's host number on the subnet; agent host ``i`` is ``_WORLD_HOST + 1 + i``.
_WORLD_HOST: Final[int] = 1
#: Subnets ``n`` to draw from: 1–250.
_SUBNETS: Final[int] = 250
#: The world's listening port (each star has its own network stack: no collisions).
PORT: Final[int] = 7447
#: Bound on one ``ip`` or ``tc`` invocation, wall seconds.
_TOOL_TIMEOUT_S: Final[float] = 30.0

#: Wall seconds the world waits for all its agents (32 LMI solves on a loaded machine).
STARTUP_TIMEOUT_S: Final[float] = 180.0
#: Wall seconds an agent keeps trying to reach the world (it may start first).
CONNECT_TIMEOUT_S: Final[float] = 60.0
#: Wall seconds an ``platoon agent`` command gets to fork all its agents.
FORK_TIMEOUT_S: Final[float] = 60.0
#: Wall seconds between looks at an agent command's children while it forks them.
_FORK_POLL_S: Final[float] = 0.05
#: Bound on a run's ticks, wall seconds per simulated second (lockstep runs slower than
#: realtime on a loaded machine; realtime takes one).
WALL_PER_SIM_S: Final[float] = 20.0
#: Wall seconds the agents get to leave after the world has finished.
AGENTS_EXIT_S: Final[float] = 60.0
#: Lines of a failed child's output quoted in the error.
_TAIL_LINES: Final[int] = 3


def _run_tool(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        list(argv), capture_output=True, text=True, timeout=_TOOL_TIMEOUT_S, check=False
    )


def _tbf_argv(ns: str, dev: str) -> list[str]:
    """The ``tc`` command that rate-limits ``dev``'s egress in namespace ``ns``."""
    return [
        "tc", "-n", ns, "qdisc", "add", "dev", dev, "root", "tbf",
        "rate", f"{RATE_MBIT}mbit", "burst", str(BURST_BYTES), "latency", f"{LATENCY_MS}ms",
    ]  # fmt: skip


def unavailable_reason() -> str | None:
    """Why the star cannot be made here, or None if it can.

    Makes a namespace with a bridge and a rate-limited veth pair in it, and deletes it.
    """
    for tool in ("ip", "tc"):
        if not shutil.which(tool):
            return f"the {tool!r} command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    tag = secrets.token_hex(3)
    probe = f"pl-probe-{tag}"
    res = _run_tool("ip", "netns", "add", probe)
    if res.returncode != 0:
        return f"'ip netns add' failed: {res.stderr.strip()}"
    try:
        for step in (
            ["ip", "-n", probe, "link", "add", f"plpb{tag}", "type", "bridge"],
            ["ip", "-n", probe, "link", "add", f"plp0{tag}", "type", "veth", "peer", "name",
             f"plp1{tag}"],
            _tbf_argv(probe, f"plp0{tag}"),
        ):  # fmt: skip
            res = _run_tool(*step)
            if res.returncode != 0:
                return f"{' '.join(step[:6])} … failed: {res.stderr.strip()}"
    finally:
        _run_tool("ip", "netns", "del", probe)
    return None


@dataclass(frozen=True)
class Link:
    """One agent host's link: the veth end in the agent host and the one on the bridge."""

    ns: str
    addr: str
    agent_end: str
    bridge_end: str


@dataclass
class Star:
    """The world's host and :data:`AGENT_HOSTS` agent hosts on a bridge (a context manager).

    Entering creates every namespace, link and qdisc; leaving deletes them, also when
    creating failed half-way or the body raised.
    """

    hosts: int = AGENT_HOSTS
    tag: str = field(default_factory=lambda: secrets.token_hex(3))
    world_ns: str = field(init=False)
    world_addr: str = field(init=False)
    bridge: str = field(init=False)
    links: list[Link] = field(init=False)

    def __post_init__(self) -> None:
        n = int(self.tag[:2], 16) % _SUBNETS + 1
        self.world_ns = f"pl-w-{self.tag}"
        self.world_addr = _SUBNET.format(n=n, host=_WORLD_HOST)
        self.bridge = f"plbr{self.tag}"  # interface names: at most 15 characters
        self.links = [
            Link(
                ns=f"pl-h{i}-{self.tag}",
                addr=_SUBNET.format(n=n, host=_WORLD_HOST + 1 + i),
                agent_end=f"pla{i}{self.tag}",
                bridge_end=f"plb{i}{self.tag}",
            )
            for i in range(self.hosts)
        ]

    @property
    def agent_ns(self) -> list[str]:
        """The agent hosts' namespaces, in order."""
        return [link.ns for link in self.links]

    def endpoint(self, port: int = PORT) -> str:
        """The world's Zenoh endpoint on the bridge."""
        return f"tcp/{self.world_addr}:{port}"

    def exec_argv(self, ns: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside namespace ``ns`` (``ip netns exec`` execs it: same pid)."""
        return ["ip", "netns", "exec", ns, *argv]

    def pids(self, ns: str) -> set[int]:
        """The pids of every process in namespace ``ns``."""
        res = self._check("ip", "netns", "pids", ns)
        return {int(p) for p in res.stdout.split()}

    def _check(self, *argv: str) -> subprocess.CompletedProcess[str]:
        res = _run_tool(*argv)
        if res.returncode != 0:
            raise BenchError(f"{' '.join(argv)} failed: {res.stderr.strip()}")
        return res

    def create(self) -> None:
        """Create the namespaces, the bridge, the links and their qdiscs."""
        w = self.world_ns
        steps = [
            ["ip", "netns", "add", w],
            ["ip", "-n", w, "link", "set", "lo", "up"],
            ["ip", "-n", w, "link", "add", self.bridge, "type", "bridge"],
            ["ip", "-n", w, "addr", "add", f"{self.world_addr}/24", "dev", self.bridge],
            ["ip", "-n", w, "link", "set", self.bridge, "up"],
        ]
        for ln in self.links:
            steps += [
                ["ip", "netns", "add", ln.ns],
                ["ip", "-n", ln.ns, "link", "set", "lo", "up"],
                # Both ends are made where they live, not in this process's namespace, where
                # another star's names could collide.
                [
                    *("ip", "-n", ln.ns, "link", "add", ln.agent_end, "type", "veth"),
                    *("peer", "name", ln.bridge_end, "netns", w),
                ],
                ["ip", "-n", ln.ns, "addr", "add", f"{ln.addr}/24", "dev", ln.agent_end],
                ["ip", "-n", ln.ns, "link", "set", ln.agent_end, "up"],
                ["ip", "-n", w, "link", "set", ln.bridge_end, "master", self.bridge],
                ["ip", "-n", w, "link", "set", ln.bridge_end, "up"],
                _tbf_argv(ln.ns, ln.agent_end),
                _tbf_argv(w, ln.bridge_end),
            ]
        for step in steps:
            self._check(*step)

    def namespaces(self) -> list[str]:
        """Every namespace of the star: the world's, then the agent hosts'."""
        return [self.world_ns, *self.agent_ns]

    def delete(self) -> None:
        """Delete every namespace (their links and qdiscs go with them)."""
        for ns in self.namespaces():
            _run_tool("ip", "netns", "del", ns)

    def leftovers(self) -> list[str]:
        """The star's namespaces that still exist (none once :meth:`delete` has run)."""
        listed = {line.split()[0] for line in _run_tool("ip", "netns", "list").stdout.splitlines()}
        return [ns for ns in self.namespaces() if ns in listed]

    def link_stats(self) -> dict[str, dict[str, int]]:
        """Each tbf qdisc's counters (bytes, packets, drops, overlimits), by link end."""
        out = {}
        for ln in self.links:
            for ns, dev, name in (
                (ln.ns, ln.agent_end, f"{ln.ns} → world"),
                (self.world_ns, ln.bridge_end, f"world → {ln.ns}"),
            ):
                res = self._check("tc", "-n", ns, "-s", "-j", "qdisc", "show", "dev", dev)
                (q,) = [q for q in json.loads(res.stdout) if q["kind"] == "tbf"]
                out[name] = {k: int(q[k]) for k in ("bytes", "packets", "drops", "overlimits")}
        return out

    def __enter__(self) -> Star:
        try:
            self.create()
        except BaseException:
            self.delete()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.delete()
        left = self.leftovers()
        if left and exc is None:
            raise BenchError(f"namespaces left behind: {', '.join(left)}")


def hosts_scenario(path: Path, duration: float, robots: int = ROBOTS) -> Path:
    """The bench's chain of ``robots`` robots (:data:`ROBOTS` by default) at one tick per
    :data:`TICK_S`."""
    chain_scenario(path, robots, duration)
    lines = path.read_text().splitlines()
    dt = [i for i, line in enumerate(lines) if line.startswith("dt = ")]
    if len(dt) != 1:  # chain_scenario's text changed: fail here, not with a wrong rate
        raise BenchError(f"{path}: expected one 'dt = ' line, found {len(dt)}")
    lines[dt[0]] = f"dt = {TICK_S!r}"
    path.write_text("\n".join(lines) + "\n")
    return path


#: The trajectory arrays a lockstep run by hand shares with the in-process run (the true
#: errors and targets stay NaN when the world runs without ``platoon run``).
COMPARED: Final[tuple[str, ...]] = ("state", "u", "requested")


def bit_identical(npz: Path, ref: Trajectory) -> bool:
    """Whether the world's ``trajectory.npz`` equals ``ref`` bit for bit on :data:`COMPARED`."""
    import numpy as np

    with np.load(npz) as got:
        return all(np.array_equal(got[k], getattr(ref, k)) for k in COMPARED)


@dataclass
class StarRun:
    """What one run over the star gave."""

    #: The world's report, ``world.json``.
    world: dict[str, Any]
    #: Wall seconds from starting the first process to the world's ``running`` line.
    startup_s: float
    #: The robots of each agent host, by namespace.
    robots: dict[str, list[str]]
    #: The tbf counters of each link end during the run (:meth:`Star.link_stats`).
    links: dict[str, dict[str, int]]


class _Lines(threading.Thread):
    """Reads a child's stdout to its end; notes when a line ending in ``mark`` came."""

    def __init__(self, stream: IO[str], mark: str) -> None:
        super().__init__(daemon=True)
        self.stream = stream
        self.mark = mark
        self.marked_at: float | None = None

    def run(self) -> None:
        for line in self.stream:
            if self.marked_at is None and line.rstrip("\n").endswith(self.mark):
                self.marked_at = time.perf_counter()


def _tail(path: Path) -> str:
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    return " | ".join(lines[-_TAIL_LINES:])


def _stop(procs: Sequence[subprocess.Popen[Any]]) -> None:
    """Terminate what still runs, kill what does not stop within the grace period."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _wait_forks(proc: subprocess.Popen[Any], count: int, what: str) -> None:
    """Wait until the agent command ``proc`` has forked its ``count`` agents."""
    import psutil

    me = psutil.Process(proc.pid)
    deadline = time.monotonic() + FORK_TIMEOUT_S
    while len(me.children()) < count:
        if proc.poll() is not None:
            raise BenchError(f"{what} exited with status {proc.returncode} before forking")
        if time.monotonic() > deadline:
            raise BenchError(f"{what} forked no {count} agents within {FORK_TIMEOUT_S:g} s")
        psutil.wait_procs([me], timeout=_FORK_POLL_S)  # returns at once if it exits


def run_star(
    star: Star,
    path: Path,
    out: Path,
    clock: str,
    *,
    run: str = "hosts",
    inspect: Callable[[dict[str, subprocess.Popen[Any]]], None] | None = None,
) -> StarRun:
    """Run scenario ``path`` over ``star``: the world in its host, the agents in theirs.

    Parameters
    ----------
    star : Star
        The hosts (entered).
    path : Path
        The scenario; only the world reads it, the agents fetch it from the world.
    out : Path
        The world's ``--out`` (``world.json``, ``trajectory.npz``), and the children's
        logs (``world.log``, ``agents-<ns>.log``).
    clock : str
        ``lockstep`` or ``realtime``.
    run : str
        The run id.
    inspect : callable, optional
        Called with each agent host's ``platoon agent`` process once all of them have
        forked their agents, and *before* the world starts (the agents keep trying to
        reach it meanwhile); for a test to look at the processes while they surely live.
        Without it, the world and the agents start at once, as ``platoon run`` starts
        them, and :attr:`StarRun.startup_s` is comparable with its start-up to tick 0.

    Raises
    ------
    BenchError
        A child failed or overran its time bound; the message quotes its last lines.
    """
    from platoon.protocol.scenario import load_scenario

    scen = load_scenario(path)
    ids = [r.id for r in scen.robots]
    per_host = -(-len(ids) // star.hosts)
    robots = {ns: ids[i * per_host : (i + 1) * per_host] for i, ns in enumerate(star.agent_ns)}
    out.mkdir(parents=True, exist_ok=True)
    # The children die with this process (``ip netns exec`` execs: this is their parent).
    env = {**os.environ, DIE_WITH_PARENT_ENV: str(os.getpid())}
    endpoint = star.endpoint()
    world_argv = platoon_argv(
        "world", str(path), "--listen", endpoint, "--run", run, "--out", str(out),
        "--clock", clock, "--startup-timeout", str(STARTUP_TIMEOUT_S),
    )  # fmt: skip
    procs: list[subprocess.Popen[Any]] = []
    agents: dict[str, subprocess.Popen[Any]] = {}
    world: subprocess.Popen[str] | None = None
    before = star.link_stats()
    try:
        t0 = time.perf_counter()
        for ns, group in robots.items():
            argv = platoon_argv("agent", *(a for r in group for a in ("--robot", r)))
            argv += ["--connect", endpoint, "--run", run]
            argv += ["--connect-timeout", str(CONNECT_TIMEOUT_S)]
            with (out / f"agents-{ns}.log").open("w") as log:
                agents[ns] = subprocess.Popen(
                    star.exec_argv(ns, argv),
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=env,
                )
            procs.append(agents[ns])
        if inspect is not None:
            for ns, proc in agents.items():
                _wait_forks(proc, len(robots[ns]), f"the agents of {ns}")
            inspect(agents)
        with (out / "world.log").open("w") as log:
            world = subprocess.Popen(
                star.exec_argv(star.world_ns, world_argv),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=log,
                text=True,
                env=env,
            )
        procs.append(world)
        lines = _Lines(cast(IO[str], world.stdout), ": running")  # a pipe, opened above
        lines.start()
        bound = STARTUP_TIMEOUT_S + WALL_PER_SIM_S * scen.sim.duration
        try:
            status = world.wait(timeout=bound)
        except subprocess.TimeoutExpired:
            raise BenchError(f"the world of {path.name} ran over {bound:g} s") from None
        if status != 0:
            raise BenchError(f"the world of {path.name} ({clock}): {_tail(out / 'world.log')}")
        for ns, proc in agents.items():
            try:
                code = proc.wait(timeout=AGENTS_EXIT_S)
            except subprocess.TimeoutExpired:
                raise BenchError(f"the agents of {ns} did not leave the finished run") from None
            if code != 0:
                raise BenchError(f"the agents of {ns}: {_tail(out / f'agents-{ns}.log')}")
        lines.join(AGENTS_EXIT_S)
        if lines.marked_at is None:
            raise BenchError(f"the world of {path.name} never printed 'running'")
        return StarRun(
            world=json.loads((out / "world.json").read_text()),
            startup_s=lines.marked_at - t0,
            robots=robots,
            links={
                end: {k: v - before[end][k] for k, v in counts.items()}
                for end, counts in star.link_stats().items()
            },
        )
    finally:
        _stop(procs)
