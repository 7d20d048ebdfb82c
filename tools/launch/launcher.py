"""``platoon run`` in distributed mode: launch the world and one agent process per robot.

Each child is started with the command a user would type (``platoon world …``,
``platoon agent --robot ID …``), so ``ps`` shows who is who. The launcher follows them by
events, not by polling: a reader thread per child pipe turns status lines and end-of-file
into items of one queue, and the main thread waits on that queue.

No process is left behind: on every exit path (success, a child failing to start, Ctrl-C,
SIGTERM) the launcher terminates the remaining children, waits for them, and kills the
ones that do not stop. Children also ask the kernel to signal them if the launcher dies
(``PR_SET_PDEATHSIG``, see :func:`platoon.tools.launch.children.die_with_parent`).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

import numpy as np
import psutil

from platoon.protocol.constants import (
    DEFAULT_DEADLINE_S,
    DEFAULT_HOLD_S,
    DEFAULT_POLICY,
    DEFAULT_STARTUP_TIMEOUT_S,
)
from platoon.protocol.faults import PROCESS_KINDS
from platoon.protocol.progress import WorldProgress
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.bus.config import reserved_loopback_endpoint
from platoon.tools.exits import EXIT_RUNTIME
from platoon.tools.launch import AGENT_STARTS, DEFAULT_AGENT_START, LaunchError
from platoon.tools.launch.agent import AgentCommand
from platoon.tools.launch.children import DIE_WITH_PARENT_ENV, STOP_GRACE_S, platoon_exe
from platoon.tools.launch.template import TEMPLATE_EXITED, AgentTemplate, ForkedProcess
from platoon.tools.verdict.records import Summary

__all__ = ["LaunchError", "LaunchOptions", "agent_command_argv", "launch"]


@dataclass(frozen=True)
class LaunchOptions:
    """What ``platoon run`` was asked for (distributed mode)."""

    out_dir: Path
    clock: str = "lockstep"
    run_id: str | None = None
    listen: str | None = None
    seed: int | None = None
    noise_free: bool = False
    deadline_s: float = DEFAULT_DEADLINE_S
    startup_timeout_s: float = DEFAULT_STARTUP_TIMEOUT_S
    policy: str = DEFAULT_POLICY
    hold_s: float = DEFAULT_HOLD_S
    record: bool = True
    secure: Path | None = None
    #: ``(robot, command)`` pairs: start ``command`` instead of our agent for ``robot``
    #: (``--agent-command``), with ``{robot}``, ``{run}``, ``{connect}`` and ``{scenario}``
    #: substituted (:func:`agent_command_argv`).
    agent_commands: tuple[tuple[str, str], ...] = ()
    #: ``(host, port)`` of a live Foxglove view of the run (``--view``), or None.
    view: tuple[str, int] | None = None
    #: With ``view``: start the agents only once a Foxglove client subscribed.
    view_wait: bool = False
    #: Called with the launcher's own status lines (the view's address).
    status: Callable[[str], None] | None = None
    #: Called with each of the world's progress lines (:class:`WorldProgress`).
    progress: Callable[[WorldProgress], None] | None = None
    #: One of :data:`platoon.tools.launch.AGENT_STARTS`.
    agent_start: str = DEFAULT_AGENT_START


def agent_command_argv(
    template: str, robot: str, run: str, connect: str, scenario: str
) -> list[str]:
    """The argv of a foreign agent: ``template`` split as a shell would, placeholders filled.

    Raises
    ------
    LaunchError
        The command is empty or its quoting is unbalanced (exit status 2).
    """
    try:
        words = shlex.split(template)
    except ValueError as exc:
        raise LaunchError(f"--agent-command for {robot}: {exc}: {template!r}", 2) from None
    if not words:
        raise LaunchError(f"--agent-command for {robot}: the command is empty", 2)
    values = {"{robot}": robot, "{run}": run, "{connect}": connect, "{scenario}": scenario}
    out = []
    for w in words:
        for key, value in values.items():
            w = w.replace(key, value)
        out.append(w)
    return out


@dataclass
class _Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen[str] | ForkedProcess
    started: float
    log: IO[str]
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=20))
    ready_at: float | None = None
    returncode: int | None = None
    group: bool = False  # in its own process group: signals go to the whole group
    eofs: int = 0  # pipes (stdout, stderr) read to their end
    phases: dict[str, float] = field(default_factory=dict)  # an agent's start-up phases
    agent: AgentCommand | None = None  # one of our agents: what it runs

    def send(self, sig: int) -> None:
        """Send ``sig`` to the child (to its whole process group if it has one)."""
        try:
            if self.group:
                os.killpg(self.proc.pid, sig)
            elif self.proc.returncode is None:  # not reaped: the pid is still this child's
                self.proc.send_signal(sig)
        except ProcessLookupError:
            pass  # already gone

    def last_error(self) -> str:
        if isinstance(self.proc, ForkedProcess) and self.proc.error is not None:
            if self.proc.error == TEMPLATE_EXITED:
                return f"{self.proc.error} (logs/template.log)"
            return self.proc.error
        for line in reversed(self.tail):
            if "error:" in line:
                return line.split("error:", 1)[1].strip()
        rc = self.returncode
        if rc is not None and rc < 0:
            try:
                return f"killed by {signal.Signals(-rc).name}"
            except ValueError:
                return f"killed by signal {-rc}"
        return self.tail[-1] if self.tail else f"exited with status {rc}"


#: An agent's start-up status line (agents/process.py): wall seconds of each phase.
_AGENT_STARTUP = re.compile(
    r": startup session=(?P<session_s>[0-9.]+) fetch=(?P<fetch_s>[0-9.]+) "
    r"design=(?P<design_s>[0-9.]+)$"
)

#: An agent's last status line (agents/process.py): what it sent and what it refused.
_AGENT_DONE = re.compile(
    r": done: (?P<commands>\d+) commands, (?P<rejected>\d+) rejected, (?P<stale>\d+) stale$"
)
_AGENT_COUNTS = ("commands", "rejected", "stale")


def _run_id(scenario: Scenario) -> str:
    base = re.sub(r"[^A-Za-z0-9_-]", "-", scenario.name)[:48] or "run"
    return f"{base}-{secrets.token_hex(3)}"


class _Launcher:
    def __init__(self, scenario_path: Path, scenario: Scenario, opts: LaunchOptions) -> None:
        self.scenario_path = scenario_path
        self.scenario = scenario
        self.opts = opts
        self.run_id = opts.run_id or _run_id(scenario)
        # A chosen port stays reserved (bound, never listening) until the run ends, so
        # that no run or test started meanwhile is given it before our world listens.
        self.ports = contextlib.ExitStack()
        scheme = "tls" if opts.secure else "tcp"
        self.endpoint = opts.listen or self.ports.enter_context(reserved_loopback_endpoint(scheme))
        self.events: queue.SimpleQueue[tuple[str, _Child, str]] = queue.SimpleQueue()
        self.children: dict[str, _Child] = {}
        self.logs = opts.out_dir / "logs"
        self.t0 = time.perf_counter()
        self.world_running_at: float | None = None
        self.proc_faults = any(f.kind in PROCESS_KINDS for f in scenario.faults)
        self.frozen: set[str] = set()
        self.restarts: dict[str, int] = {}
        self.replaced: list[_Child] = []  # agents killed and restarted: logs closed at the end
        # What each agent refused, from its last status line (summed over restarts).
        self.agent_counts: dict[str, dict[str, int]] = {}
        self.view_watched = False
        self.template: AgentTemplate | None = None

    def _secure(self) -> list[str]:
        return [] if self.opts.secure is None else ["--secure", str(self.opts.secure)]

    def _overrides(self) -> list[str]:
        args = []
        if self.opts.seed is not None:
            args += ["--seed", str(self.opts.seed)]
        if self.opts.noise_free:
            args.append("--noise-free")
        return args

    def spawn(
        self,
        name: str,
        argv: list[str],
        log_name: str | None = None,
        group: bool = False,
        pass_fds: tuple[int, ...] = (),
    ) -> _Child:
        """Start a child; ``group``: in its own process group, signalled as a whole.

        A foreign agent (``--agent-command``) may be a wrapper (``sh -c …``) whose own
        children would outlive a signal to it alone.
        """
        env = dict(os.environ, **{DIE_WITH_PARENT_ENV: str(os.getpid())})
        log = (self.logs / f"{log_name or name}.log").open("w")
        started = time.perf_counter()
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE if name == "world" and self.proc_faults else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
            env=env,
            start_new_session=group,
            pass_fds=pass_fds,
        )
        return self._follow(_Child(name, argv, proc, started, log, group=group))

    def _follow(self, child: _Child) -> _Child:
        self.children[child.name] = child
        proc = child.proc
        for stream, kind in ((proc.stdout, "out"), (proc.stderr, "err")):
            threading.Thread(target=self._pump, args=(child, stream, kind), daemon=True).start()
        return child

    def start_agent(self, cmd: AgentCommand, log_name: str | None = None) -> _Child:
        """Start one of our agents: forked from the template if there is one."""
        name = f"agent-{cmd.robot}"
        if self.template is None:
            child = self.spawn(name, cmd.argv(), log_name)
        else:
            log = (self.logs / f"{log_name or name}.log").open("w")
            started = time.perf_counter()
            try:
                proc = self.template.fork(cmd)
            except Exception:
                log.close()
                raise
            child = self._follow(_Child(name, cmd.argv(), proc, started, log))
        child.agent = cmd
        return child

    def _start_template(self) -> None:
        """Start the agent template: its imports overlap the world's start-up."""
        self.template = AgentTemplate(
            spawn=lambda argv, fd: self.spawn("template", argv, pass_fds=(fd,)).proc,
            notify=lambda: self.events.put(("wake", None, "")),  # type: ignore[arg-type]
        )

    def _pump(self, child: _Child, stream: IO[str], kind: str) -> None:
        for line in stream:
            line = line.rstrip("\n")
            self.events.put((kind, child, line))
        self.events.put(("eof-" + kind, child, ""))

    def next_event(self, timeout: float | None) -> tuple[str, _Child, str] | None:
        try:
            return self.events.get(timeout=timeout)
        except queue.Empty:
            return None

    def _note(self, kind: str, child: _Child, line: str) -> None:
        if kind == "wake":  # the template answered: a waiting predicate may now hold
            return
        if kind in ("out", "err"):
            child.log.write(line + "\n")
            child.log.flush()
            child.tail.append(line)
            if kind == "out" and line.endswith(": ready") and child.ready_at is None:
                child.ready_at = time.perf_counter()
            if child.name == "world" and kind == "out" and line.endswith(": running"):
                self.world_running_at = time.perf_counter()
            if kind == "out" and child.name.startswith("agent-"):
                self._agent_done(child.name.removeprefix("agent-"), line)
                m = _AGENT_STARTUP.search(line)
                if m is not None:
                    child.phases = {k: float(v) for k, v in m.groupdict().items()}
            if child.name == "view" and kind == "out" and line.endswith(": watched"):
                self.view_watched = True
            if child.name == "view" and kind == "out" and ": serving " in line:
                if self.opts.status is not None:
                    self.opts.status("view: " + line.rsplit(": serving ", 1)[1])
            if child.name == "world" and kind == "out" and self.opts.progress is not None:
                progress = WorldProgress.parse(line)
                if progress is not None:
                    self.opts.progress(progress)
            if child.name == "world" and kind == "out" and ": fault " in line:
                words = line.rsplit(": fault ", 1)[1].split()
                if len(words) == 2:
                    self._process_fault(child, *words)
        else:
            child.eofs += 1
            if kind == "eof-err":
                child.returncode = child.proc.wait()

    def _agent_done(self, robot: str, line: str) -> None:
        m = _AGENT_DONE.search(line)
        if m is not None:
            counts = self.agent_counts.setdefault(robot, dict.fromkeys(_AGENT_COUNTS, 0))
            for name in _AGENT_COUNTS:
                counts[name] += int(m[name])

    def _process_fault(self, world: _Child, action: str, robot: str) -> None:
        """Carry out a process fault the world asked for, and acknowledge it on its stdin."""
        name = f"agent-{robot}"
        child = self.children.get(name)
        outcome = "ok"
        try:
            if child is None or (action != "restart" and child.proc.poll() is not None):
                outcome = f"error: no running agent process for {robot}"
            elif action == "kill":
                self._thaw(child)
                child.send(signal.SIGKILL)
                child.proc.wait()
            elif action == "restart":
                n = self.restarts[robot] = self.restarts.get(robot, 0) + 1
                self.replaced.append(child)
                log_name = f"{name}.restart{n}"
                if child.agent is not None:
                    self.start_agent(child.agent, log_name=log_name)
                else:
                    self.spawn(name, child.argv, log_name=log_name, group=child.group)
            elif action == "freeze":
                child.send(signal.SIGSTOP)
                self.frozen.add(name)
                _wait_stopped(child.proc.pid)
            elif action == "thaw":
                self._thaw(child)
            else:
                outcome = f"error: unknown process fault {action!r}"
        except OSError as exc:
            outcome = f"error: {exc}"
        if world.proc.stdin is not None:
            try:
                world.proc.stdin.write(f"ack {action} {robot} {outcome}\n")
                world.proc.stdin.flush()
            except OSError:
                pass  # the world is gone; its exit is handled as usual

    def _thaw(self, child: _Child) -> None:
        if child.name in self.frozen:
            self.frozen.discard(child.name)
            if child.proc.poll() is None:
                child.send(signal.SIGCONT)

    def wait_for(self, predicate: Any, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            left = deadline - time.monotonic()
            if left <= 0:
                raise LaunchError(f"timed out after {timeout:g} s waiting for {what}", 5)
            ev = self.next_event(left)
            if ev is not None:
                self._note(*ev)
                self._check_failures()

    def _check_failures(self) -> None:
        world = self.children.get("world")
        if world is not None and world.returncode is not None and world.returncode != 0:
            raise LaunchError(f"world failed: {world.last_error()}", world.returncode)
        template = self.children.get("template")
        if (
            self.world_running_at is not None
            and template is not None
            and template.returncode not in (None, 0)
        ):
            # Infrastructure, not a scenario's fault: its agents died with it.
            raise LaunchError(
                f"template failed: {template.last_error()}; its agents died with it",
                template.returncode if template.returncode > 0 else EXIT_RUNTIME,
            )
        if self.world_running_at is None:
            for child in sorted(self.children.values(), key=lambda c: c.name != "template"):
                if child.name == "world" or child.returncode in (None, 0):
                    continue
                if (
                    isinstance(child.proc, ForkedProcess)
                    and child.proc.error == TEMPLATE_EXITED
                    and template is not None
                    and template.returncode is None
                ):
                    continue  # the template's own failure, reported once its exit is read
                raise LaunchError(
                    f"{child.name} failed to start: {child.last_error()}", child.returncode
                )

    def start(self) -> None:
        self.logs.mkdir(parents=True, exist_ok=True)
        o = self.opts
        scen = str(self.scenario_path)
        wait = ["--connect-timeout", repr(o.startup_timeout_s)]
        if o.view is not None and o.view_wait:
            # Before the world: its start-up clock must not run while a person opens the
            # app. The wait is bounded by --startup-timeout, a clock of its own.
            self._spawn_view(wait, *o.view)
            self.wait_for(lambda: self.view_watched, o.startup_timeout_s, "a Foxglove client")
        world_argv = [
            platoon_exe(),
            "world",
            scen,
            "--listen",
            self.endpoint,
            "--run",
            self.run_id,
            "--out",
            str(o.out_dir),
            "--clock",
            o.clock,
            "--deadline",
            repr(o.deadline_s),
            "--startup-timeout",
            repr(o.startup_timeout_s),
            "--policy",
            o.policy,
            "--hold",
            repr(o.hold_s),
            *self._overrides(),
            *self._secure(),
        ]
        if o.record:
            world_argv.append("--expect-recorder")
        if self.proc_faults:
            world_argv.append("--process-faults")
        foreign = dict(o.agent_commands)
        ours = any(r.id not in foreign for r in self.scenario.robots)
        # The template needs Linux (pidfds, the parent-death signal); elsewhere, exec.
        if o.agent_start == "fork" and ours and sys.platform.startswith("linux"):
            self._start_template()
        self.spawn("world", world_argv)
        # The recorder and the agents start at once, not after the world listens: their
        # imports (an agent's cvxpy above all) overlap the world's start-up, and each keeps
        # trying to connect until the world listens (docs/performance.md, "Start-up").
        if o.record:
            self.spawn(
                "recorder",
                [
                    platoon_exe(),
                    "record",
                    "--run",
                    self.run_id,
                    "-o",
                    str(o.out_dir / "session.mcap"),
                    "--connect",
                    self.endpoint,
                    *wait,
                    "--stats",
                    str(o.out_dir / "recorder.json"),
                    *self._secure(),
                ],
            )

        if o.view is not None:
            if "view" not in self.children:
                self._spawn_view(wait, *o.view)
            self._view_ready()
        for robot in self.scenario.robots:
            if robot.id in foreign:
                continue
            self.start_agent(
                AgentCommand(
                    robot=robot.id,
                    scenario=scen,
                    connect=(self.endpoint,),
                    connect_timeout_s=o.startup_timeout_s,
                    secure=None if o.secure is None else str(o.secure),
                    run=self.run_id,
                    seed=o.seed,
                    noise_free=o.noise_free,
                )
            )
        if foreign:
            # A foreign agent need not retry its connection as ours do: start it once the
            # world listens.
            world = self.children["world"]
            self.wait_for(lambda: world.ready_at is not None, o.startup_timeout_s, "the world")
            for robot in self.scenario.robots:
                if robot.id in foreign:
                    argv = agent_command_argv(
                        foreign[robot.id], robot.id, self.run_id, self.endpoint, scen
                    )
                    self.spawn(f"agent-{robot.id}", argv, group=True)
        self.wait_for(
            lambda: self.world_running_at is not None, o.startup_timeout_s + 10.0, "tick 0"
        )

    def _spawn_view(self, wait: list[str], host: str, port: int) -> _Child:
        """Start the live view (with ``view_wait``, it waits for a Foxglove client before
        it connects to the bus)."""
        from platoon.tools.view.process import view_argv

        extra = [*wait, *self._secure(), *(["--wait-client"] if self.opts.view_wait else [])]
        # Its scenario as the agents get it: the view serves its channels before the bus.
        extra += [str(self.scenario_path), *self._overrides()]
        return self.spawn("view", view_argv(self.run_id, self.endpoint, host, port, extra))

    def _view_ready(self) -> None:
        """Wait until the view is subscribed.

        The agents start only then: the world cannot start before they are up, so the
        view sees tick 0. The cost is the view's start-up, about a second, no longer
        overlapping the agents' imports.
        """
        view = self.children["view"]
        self.wait_for(lambda: view.ready_at is not None, self.opts.startup_timeout_s, "the view")

    def wait_world(self) -> None:
        world = self.children["world"]
        while world.returncode is None:
            ev = self.next_event(None)
            if ev is not None:
                self._note(*ev)
        self._check_failures()

    def stop_all(self) -> None:
        """Ask every child still running to stop; kill those that do not.

        The template is never signalled while its agents run (its death would kill them
        all at once): it is closed, exits once its agents have ended, and is killed only
        if it has not by then.
        """
        if self.template is not None:
            self.template.close()
        for child in self.children.values():
            self._thaw(child)  # a stopped process would not see SIGTERM
        template = self.children.get("template")
        alive = [c for c in self.children.values() if c.proc.poll() is None and c is not template]
        deadline = time.monotonic() + STOP_GRACE_S
        # Agents exit on the world's stop event; give them the grace period first.
        for child in alive:
            try:
                child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.send(signal.SIGTERM)
        for child in alive:
            try:
                child.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                child.send(signal.SIGKILL)
                child.proc.wait()
        if template is not None:
            try:
                template.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                template.send(signal.SIGKILL)
                template.proc.wait()
        for child in (*self.children.values(), *self.replaced):
            if child.group:  # whatever a foreign agent left behind in its group
                child.send(signal.SIGKILL)
        # Their last lines (an agent's "done:" counts) may still be in the pipes.
        deadline = time.monotonic() + STOP_GRACE_S
        while any(c.eofs < 2 for c in (*self.children.values(), *self.replaced)):
            ev = self.next_event(max(0.0, deadline - time.monotonic()))
            if ev is None:
                break
            self._note(*ev)
        for child in self.children.values():
            child.returncode = child.proc.returncode
            child.log.close()
        for child in self.replaced:
            if child.proc.poll() is None:
                child.send(signal.SIGKILL)
            child.proc.wait()
            child.log.close()
        for child in (*self.children.values(), *self.replaced):
            if isinstance(child.proc, ForkedProcess):
                child.proc.close()

    def terminate_all(self) -> None:
        for child in self.children.values():
            if child.proc.poll() is None and child.name != "template":
                child.send(signal.SIGTERM)
        self.stop_all()


def _wait_stopped(pid: int, timeout: float = STOP_GRACE_S) -> None:
    """Return once ``pid`` is in the stopped state (SIGSTOP is asynchronous)."""
    proc = psutil.Process(pid)
    deadline = time.monotonic() + timeout
    while proc.status() != psutil.STATUS_STOPPED:
        if time.monotonic() > deadline:
            raise OSError(f"process {pid} did not stop within {timeout:g} s")
        time.sleep(0.001)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def launch(scenario_path: Path, scenario: Scenario, opts: LaunchOptions) -> Summary:
    """Run ``scenario`` as separate processes and return its summary.

    Raises
    ------
    LaunchError
        A child failed (the message names it and gives its reason; ``status`` is the exit
        status to return), or the run timed out.
    KeyboardInterrupt
        Ctrl-C or SIGTERM; every child has been stopped when it propagates.
    """
    ids = {r.id for r in scenario.robots}
    seen: set[str] = set()
    for robot, command in opts.agent_commands:
        if robot not in ids:
            known = ", ".join(sorted(ids))
            raise LaunchError(
                f"--agent-command: no robot {robot!r} in the scenario (ids: {known})", 2
            )
        if robot in seen:
            raise LaunchError(f"--agent-command: robot {robot!r} is given twice", 2)
        seen.add(robot)
        argv = agent_command_argv(command, robot, "run", "endpoint", "scenario")
        if shutil.which(argv[0]) is None:
            raise LaunchError(f"--agent-command for {robot}: no program {argv[0]!r}", 2)
    if opts.agent_commands and opts.secure is not None:
        raise LaunchError(
            "--agent-command runs a program without our credentials; not with --secure", 2
        )
    if opts.agent_start not in AGENT_STARTS:
        raise LaunchError(
            f"agent_start must be one of {', '.join(AGENT_STARTS)}, not {opts.agent_start!r}", 2
        )
    launcher = _Launcher(scenario_path, scenario, opts)
    previous = signal.signal(signal.SIGTERM, _on_signal)
    clean = False
    try:
        launcher.start()
        launcher.wait_world()
        clean = True
    finally:
        if clean:
            launcher.stop_all()
        else:
            launcher.terminate_all()
        launcher.ports.close()
        signal.signal(signal.SIGTERM, previous)
    return _summary(launcher)


def _summary(launcher: _Launcher) -> Summary:
    # Imported only now: they load the LMI stack (cvxpy), a second or more that would
    # otherwise delay the world's start (docs/performance.md).
    from platoon.tools.verdict.summary import DesignInfo, build_summary
    from platoon.tools.verdict.truth import fill_true_errors

    out = launcher.opts.out_dir
    report = json.loads((out / "world.json").read_text())
    traj = Trajectory.load(out / "trajectory.npz")
    scenario = launcher.scenario
    if launcher.opts.seed is not None or launcher.opts.noise_free:
        scenario = scenario.with_overrides(
            seed=launcher.opts.seed, noise_free=launcher.opts.noise_free
        )
    fill_true_errors(scenario, traj)
    traj.save(out / "trajectory.npz")
    designs = {
        rid: DesignInfo(
            method=a["method"],
            K=np.array(a["K"]),
            P=np.array(a["P"]),
            certificate=a["certificate"],
            law=a.get("law"),
        )
        for rid, a in report["agents"].items()
    }
    startup = {}
    for rid in designs:
        child = launcher.children.get(f"agent-{rid}")
        ready = None if child is None or child.ready_at is None else child.ready_at - child.started
        startup[rid] = {"ready_s": ready, "solve_s": report["agents"][rid]["startup_s"]}
        if child is not None:
            startup[rid]["started_s"] = child.started - launcher.t0
            proc = child.proc
            if isinstance(proc, ForkedProcess) and proc.forked_at is not None:
                startup[rid]["fork_s"] = proc.forked_at - child.started
            startup[rid].update(child.phases)
    to_tick0 = (
        None if launcher.world_running_at is None else launcher.world_running_at - launcher.t0
    )
    template = launcher.children.get("template")
    bus = dict(report["bus"])
    bus["events"] = len(report["events"])
    bus["agents"] = {rid: launcher.agent_counts.get(rid) for rid in designs}
    recorder_stats = out / "recorder.json"
    if launcher.opts.record:
        if not recorder_stats.exists():
            raise LaunchError("the recorder wrote no statistics: see logs/recorder.log", 4)
        rec = json.loads(recorder_stats.read_text())
        bus["recorded"] = {
            "file": str(out / "session.mcap"),
            "messages": rec["total_messages"],
            "per_key": rec["messages"],
            "gaps": rec["gaps"],
            "total_gaps": rec["total_gaps"],
        }

    extra = {
        "run_id": launcher.run_id,
        "endpoint": launcher.endpoint,
        "clock": report["clock"],
        "policy": report["policy"],
        "bus": bus,
        "agents": startup,
        "startup_to_tick0_s": to_tick0,
        "agent_start": "exec" if template is None else "fork",
        "template_ready_s": (
            None
            if template is None or template.ready_at is None
            else template.ready_at - launcher.t0
        ),
        "realtime": report["realtime"],
        "exit_codes": {c.name: c.returncode for c in launcher.children.values()},
    }
    return build_summary(
        scenario,
        traj,
        designs,
        report["saturations"],
        mode="distributed",
        wall_time=report["wall_time"],
        faults=report["faults"],
        extra=extra,
        lockstep=report["clock"] == "lockstep",
    )
