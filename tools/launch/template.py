"""The agent template: one process imports the numerical stack once and forks the agents.

Every agent needs cvxpy, SciPy, Clarabel and numpy for its own LMI solve; imported in
each agent process they cost about a second of CPU per robot, the bulk of a run's
start-up on two cores (docs/performance.md, "Start-up"). ``platoon run`` therefore starts
one *template* process that imports them, freezes its heap (:mod:`platoon.protocol.heap`)
and then forks one agent per robot on request. Each forked agent then runs exactly what
``platoon agent`` runs (:func:`platoon.tools.launch.agent.serve_agent`): it opens its own
Zenoh session, fetches the scenario and solves its own LMI, in its own process. The
template never opens a session, so no Zenoh runtime exists when it forks (a forked Tokio
runtime would be broken), and it is single-threaded when it forks but for the numerical
libraries' own thread pools (OpenBLAS's, of numpy and of SciPy), which handle ``fork``
themselves.

The forked agents share the stack's pages with the template (copy on write) until they
write to them; the frozen heap keeps Python's collector from touching them.

The launcher side is :class:`AgentTemplate`, a context manager; the template side is
:func:`serve_template` (``python -m platoon.tools.launch.template --fd N``). They talk
over a Unix ``SOCK_SEQPACKET`` socket pair, one JSON message per packet:

=========================  =================  ==============================================
message                    file descriptors   meaning
=========================  =================  ==============================================
``{"agent": {...}}``       stdout, stderr     launcher → template: fork an agent running
                                              this :class:`AgentCommand`, its output on
                                              these two pipes
``{"pid": P}``             a pidfd of P       template → launcher: forked, in request order
``{"error": "..."}``       none               template → launcher: could not fork
``{"exit": P, "status"}``  none               template → launcher: P exited with ``status``
                                              (negative: killed by that signal)
=========================  =================  ==============================================

When the launcher closes its end, the template waits for its agents to end (the
launcher stops them) and exits. When the launcher dies, the kernel signals the template
(``PR_SET_PDEATHSIG``), and the agents, whose parent it is, die with it.

Why not :mod:`multiprocessing`'s ``forkserver``: it would hand each agent the server's
own stdout and stderr (the launcher logs and follows each agent's own), it has no public
way to stop its server (which would outlive a run started from a notebook), it ignores a
module that fails to preload, and ``ps`` would show its children as the server; here
each shows the command line it stands for (``setproctitle``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any, Final, NoReturn

from platoon.protocol.heap import freeze_startup_heap
from platoon.tools.console import enable_stack_dumps, enable_zenoh_log, setup_logging
from platoon.tools.exits import EXIT_RUNTIME
from platoon.tools.launch.agent import AgentCommand, agent_main
from platoon.tools.launch.children import DIE_WITH_PARENT_ENV, die_with_parent, python_module_argv

__all__ = [
    "PRELOAD",
    "TEMPLATE_EXITED",
    "TEMPLATE_TITLE",
    "AgentTemplate",
    "ForkedProcess",
    "fork_each",
    "preload",
    "serve_template",
    "template_argv",
]

#: What the template imports before it forks: the agent's command and process (Zenoh's
#: module, without a session), its controllers and LMI design (cvxpy, SciPy, Clarabel,
#: numpy), the scenario schema and the bus configuration. An ImportError is fatal.
PRELOAD: Final[tuple[str, ...]] = (
    "numpy",
    "scipy.linalg",
    "scipy.sparse",
    "cvxpy",
    "clarabel",
    "platoon.protocol.scenario",
    "platoon.agents.build",
    "platoon.agents.lmi",
    "platoon.agents.process",
    "platoon.tools.bus.config",
    "platoon.tools.bus.security",
    "platoon.tools.launch.agent",
)

#: Largest message either side sends, bytes (an agent's argv with long paths fits).
_PACKET: Final[int] = 1 << 16

#: The word a template prints on stdout once it takes requests.
READY: Final[str] = "ready"

#: Why a request failed when the template exited before answering it.
TEMPLATE_EXITED: Final[str] = "the agent template exited"

#: What ``ps`` shows of the template.
TEMPLATE_TITLE: Final[str] = "platoon agent-template"

#: Wall seconds :meth:`ForkedProcess.send_signal` waits for the template's answer to the
#: fork request of the process it signals.
FORK_ANSWER_S: Final[float] = 5.0


def preload() -> None:
    """Import :data:`PRELOAD` (what every forked agent then finds imported)."""
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)


def template_argv(fd: int) -> list[str]:
    """The command that starts a template serving requests on socket ``fd``."""
    return python_module_argv("platoon.tools.launch.template", "--fd", str(fd))


# --- the template's side ---------------------------------------------------------------------


def _exit_after(job: Callable[[], None]) -> NoReturn:
    """In a forked process: run ``job``, then exit with its status; never return to the
    code that forked (the template's loop, or :func:`fork_each`'s)."""
    code = 1
    try:
        job()
        code = 0
    except SystemExit as exc:
        code = _exit_code(exc)
    except BaseException:
        traceback.print_exc()
    finally:
        with contextlib.suppress(BaseException):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _child(cmd: AgentCommand, out_fd: int, err_fd: int, inherited: list[int]) -> NoReturn:
    """In the forked process: become the agent, with its own output, then exit."""

    def become() -> None:
        for fd in inherited:
            os.close(fd)
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        for fd in (null, out_fd, err_fd):
            os.close(fd)
        # The agent dies with the template, its parent, whose pid the environment holds
        # (serve_template): had it died already, the agent stops at once.
        die_with_parent()
        import setproctitle

        setproctitle.setproctitle(cmd.title())
        setup_logging(cmd.verbose)
        agent_main(cmd)

    _exit_after(become)


def _send(sock: socket.socket, msg: dict[str, Any], fds: list[int] | None = None) -> None:
    socket.send_fds(sock, [json.dumps(msg).encode()], fds or [])


def serve_template(fd: int) -> int:
    """Serve fork requests on socket ``fd`` until the launcher closes it; the exit status.

    The numerical stack is imported first (:func:`preload`), and ``ready`` printed when the
    template takes requests.
    """
    die_with_parent()
    # What the forked agents check their parent against (children.die_with_parent).
    os.environ[DIE_WITH_PARENT_ENV] = str(os.getpid())
    # Ctrl-C reaches the whole terminal's process group: the launcher decides what stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sock = socket.socket(fileno=fd)
    preload()
    import setproctitle

    setproctitle.setproctitle(TEMPLATE_TITLE)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    # What the agents inherit stays out of their collectors' reach.
    freeze_startup_heap()
    print(f"platoon-agent-template: {READY}", flush=True)
    children: set[int] = set()
    closing = False
    while not (closing and not children):
        for key, _ in sel.select():
            if key.fileobj is sock:
                msg, fds, _, _ = socket.recv_fds(sock, _PACKET, 2, socket.MSG_CMSG_CLOEXEC)
                if not msg:  # the launcher closed its end: wait for the agents to end
                    closing = True
                    sel.unregister(sock)
                    continue
                own = [fd, wake_r, wake_w, sel.fileno()]
                _fork_one(sock, msg, fds, own, children)
            else:
                os.read(wake_r, 4096)
                _reap(sock, children)
    return 0


def _fork_one(
    sock: socket.socket, msg: bytes, fds: list[int], own: list[int], children: set[int]
) -> None:
    try:
        if len(fds) != 2:
            raise ValueError("a request needs two file descriptors")
        cmd = AgentCommand.from_dict(json.loads(msg)["agent"])
    except (KeyError, TypeError, ValueError) as exc:  # JSONDecodeError is a ValueError
        for f in fds:
            os.close(f)
        _send(sock, {"error": f"a bad request: {exc}"})
        return
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        pid = os.fork()
    except OSError as exc:
        for f in fds:
            os.close(f)
        _send(sock, {"error": f"fork failed: {exc}"})
        return
    if pid == 0:
        _child(cmd, fds[0], fds[1], own)
    for f in fds:
        os.close(f)
    children.add(pid)
    pidfd = os.pidfd_open(pid)
    try:
        _send(sock, {"pid": pid}, [pidfd])
    finally:
        os.close(pidfd)


def _reap(sock: socket.socket, children: set[int]) -> None:
    while children:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            children.clear()
            return
        if pid == 0:
            return
        children.discard(pid)
        with contextlib.suppress(OSError):  # the launcher is gone: nobody to tell
            _send(sock, {"exit": pid, "status": os.waitstatus_to_exitcode(status)})


def _exit_code(exc: SystemExit) -> int:
    code = exc.code
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def fork_each(jobs: dict[str, tuple[str, Callable[[], None]]]) -> None:
    """Run each job in a process of its own, forked from this one; wait for them all.

    ``jobs``: name → (what ``ps`` shows of its process, the job).

    ``platoon agent --robot A --robot B …``: this process imports the numerical stack
    (:func:`preload`) and freezes its heap, then forks one agent per robot, each of which
    opens its own session and solves its own design; no session exists here. The agents
    write to this process's stdout and stderr (their lines name their robot), and die with
    it (``PR_SET_PDEATHSIG``). A SIGTERM is passed on to every agent; Ctrl-C reaches them
    from the terminal.

    Raises
    ------
    SystemExit
        With the status of the first job (in the order given) that failed: its own
        status, or :data:`~platoon.tools.exits.EXIT_RUNTIME` if a signal killed it (the
        line says which), or :data:`~platoon.tools.exits.EXIT_INTERRUPTED` after a SIGTERM.
    """
    from platoon.tools.exits import EXIT_INTERRUPTED, EXIT_RUNTIME, fail

    preload()
    freeze_startup_heap()
    os.environ[DIE_WITH_PARENT_ENV] = str(os.getpid())
    terminated = False
    names: dict[int, str] = {}
    live: set[int] = set()  # forked and not yet reaped: the only pids ever signalled

    def forward(signum: int, frame: object) -> None:
        nonlocal terminated
        terminated = True
        for pid in live:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)

    # A signal may be delivered to any thread (the numerical libraries' pools run some),
    # and then no blocking wait of the main thread is interrupted to run the handlers: the
    # main thread waits on the signal wakeup pipe, which every signal writes to.
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    previous_wakeup = signal.set_wakeup_fd(wake_w)
    previous = {
        signal.SIGTERM: signal.signal(signal.SIGTERM, forward),
        signal.SIGINT: signal.signal(signal.SIGINT, signal.SIG_IGN),
        # A handler of its own, so that a child's exit writes to the wakeup pipe.
        signal.SIGCHLD: signal.signal(signal.SIGCHLD, lambda signum, frame: None),
    }
    term = {signal.SIGTERM}
    try:
        for name, (title, job) in jobs.items():
            if terminated:
                break  # a SIGTERM came while forking: fork no more
            sys.stdout.flush()
            sys.stderr.flush()
            # A SIGTERM waits until the new pid is in `live` (parent) or the child's own
            # handlers are back (child): neither side can miss it or take the other's.
            signal.pthread_sigmask(signal.SIG_BLOCK, term)
            pid = os.fork()
            if pid == 0:

                def become(title: str = title, job: Callable[[], None] = job) -> None:
                    signal.set_wakeup_fd(previous_wakeup)
                    os.close(wake_r)
                    os.close(wake_w)
                    for sig, handler in previous.items():
                        signal.signal(sig, handler)
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, term)
                    die_with_parent()
                    import setproctitle

                    setproctitle.setproctitle(title)
                    job()

                _exit_after(become)
            names[pid] = name
            live.add(pid)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, term)
            # The event a caller (or a test) can wait on: this robot's process exists.
            print(f"platoon-agent {name}: forked, pid {pid}", flush=True)
        statuses: dict[str, int] = {}
        while live:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:  # none has ended: wait for a signal (a child's exit, a SIGTERM)
                select.select([wake_r], [], [])
                with contextlib.suppress(BlockingIOError):
                    os.read(wake_r, 4096)
                continue
            live.discard(pid)
            if pid in names:
                statuses[names[pid]] = os.waitstatus_to_exitcode(status)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        signal.set_wakeup_fd(previous_wakeup)
        os.close(wake_r)
        os.close(wake_w)
    if terminated:
        fail("agent: interrupted; every agent process was stopped", EXIT_INTERRUPTED)
    for name in jobs:
        code = statuses[name]
        if code > 0:
            raise SystemExit(code)  # the agent printed its own error line
        if code < 0:
            fail(f"agent {name}: killed by {_signal_name(-code)}", EXIT_RUNTIME)


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:  # a real-time signal has no name
        return f"signal {signum}"


# --- the launcher's side ---------------------------------------------------------------------


class ForkedProcess:
    """An agent forked by the template, with the part of :class:`subprocess.Popen`'s
    interface the launcher uses (``pid``, ``returncode``, ``poll``, ``wait``,
    ``send_signal``), and its output pipes (``stdout``, ``stderr``, text).

    Its pidfd stays open until :meth:`close`, so a signal sent after the agent was reaped
    fails with :class:`ProcessLookupError` instead of reaching a process that took its
    pid; a lock keeps the reader thread and the launcher's thread from using and closing
    it at once.
    """

    stdin = None

    def __init__(self, stdout: Any, stderr: Any) -> None:
        self.stdout = stdout
        self.stderr = stderr
        self.pid: int = -1
        self.returncode: int | None = None
        self._pidfd: int | None = None
        self._lock = threading.Lock()
        self._forked = threading.Event()
        self._exited = threading.Event()
        self.error: str | None = None
        #: ``time.perf_counter()`` when the template answered (forked, or failed to).
        self.forked_at: float | None = None

    @property
    def forked(self) -> bool:
        """The template answered this request (with a pid, or an error)."""
        return self._forked.is_set()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._exited.wait(timeout):
            raise subprocess.TimeoutExpired(f"agent {self.pid}", timeout or 0.0)
        code = self.returncode
        if code is None:  # _set_exit sets it before the event
            raise RuntimeError("an exited agent without a status")
        return code

    def send_signal(self, sig: int) -> None:
        """Signal the agent through its pidfd (never another process that took its pid).

        Raises
        ------
        ProcessLookupError
            The template never forked it, or it has ended.
        """
        self._forked.wait(FORK_ANSWER_S)
        with self._lock:
            if self._pidfd is None:
                raise ProcessLookupError(f"no agent process: {self.error or 'not forked yet'}")
            signal.pidfd_send_signal(self._pidfd, sig)  # ESRCH: ProcessLookupError

    def close(self) -> None:
        """Release the pidfd (the launcher is done with this process)."""
        with self._lock:
            if self._pidfd is not None:
                os.close(self._pidfd)
                self._pidfd = None

    def _set_forked(self, pid: int | None, pidfd: int | None, error: str | None) -> None:
        if pid is not None:
            self.pid = pid
        self.forked_at = time.perf_counter()
        with self._lock:
            self._pidfd = pidfd
        self.error = error
        self._forked.set()
        if error is not None:
            self._set_exit(-1)

    def _set_exit(self, status: int) -> None:
        self.returncode = status
        self._exited.set()


class AgentTemplate:
    """The launcher's end of a template (a context manager).

    Parameters
    ----------
    spawn : callable
        Starts the template process from its argv and the file descriptor to pass
        (the launcher's own ``spawn``, so that the template's output is logged and its
        failure seen like any child's).
    notify : callable
        Called (from the reader thread) whenever a reply arrives, so that a launcher
        waiting on its event queue wakes up.
    """

    def __init__(self, spawn: Callable[[list[str], int], Any], notify: Callable[[], None]):
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        self._notify = notify
        self._lock = threading.Lock()
        self._pending: list[ForkedProcess] = []  # requests not yet answered, in order
        self._by_pid: dict[int, ForkedProcess] = {}
        self._closed = False  # no more requests: closed by the launcher, or the template gone
        try:
            self.process = spawn(template_argv(theirs.fileno()), theirs.fileno())
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self._reader = threading.Thread(target=self._read, name="template-reader", daemon=True)
        self._reader.start()

    def __enter__(self) -> AgentTemplate:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def fork(self, cmd: AgentCommand) -> ForkedProcess:
        """Ask for an agent running ``cmd``; returns at once (``forked`` tells when the
        template answered). Once the template is closed or gone, the process returned has
        failed (``error`` says why), as a request the template did not answer would."""
        out_r, out_w = os.pipe()
        err_r, err_w = os.pipe()
        proc = ForkedProcess(os.fdopen(out_r, "r", buffering=1), os.fdopen(err_r, "r", buffering=1))
        try:
            with self._lock:
                if self._closed:
                    error = TEMPLATE_EXITED
                else:
                    self._pending.append(proc)
                    try:
                        _send(self._sock, {"agent": cmd.to_dict()}, [out_w, err_w])
                        error = None
                    except OSError:
                        self._pending.remove(proc)
                        error = TEMPLATE_EXITED
        finally:
            os.close(out_w)
            os.close(err_w)
        if error is not None:  # its pipes are at their end: the launcher reads EOF
            proc._set_forked(None, None, error)
        return proc

    def close(self) -> None:
        """Tell the template to exit once its agents have ended (idempotent)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                with contextlib.suppress(OSError):
                    self._sock.shutdown(socket.SHUT_WR)

    def _read(self) -> None:
        try:
            while True:
                try:
                    msg, fds, _, _ = socket.recv_fds(
                        self._sock, _PACKET, 1, socket.MSG_CMSG_CLOEXEC
                    )
                except OSError:
                    break
                if not msg:
                    break
                self._handle(json.loads(msg), fds)
                self._notify()
        finally:
            with self._lock:  # no request is being sent while the socket goes
                self._closed = True
                self._sock.close()
            self._gone()
            self._notify()

    def _handle(self, msg: dict[str, Any], fds: list[int]) -> None:
        if "exit" in msg:
            proc = self._by_pid.pop(msg["exit"], None)
            if proc is not None:
                proc._set_exit(int(msg["status"]))
            return
        with self._lock:
            proc = self._pending.pop(0)
        if "pid" in msg:
            self._by_pid[msg["pid"]] = proc
            proc._set_forked(msg["pid"], fds[0] if fds else None, None)
        else:
            for f in fds:
                os.close(f)
            proc._set_forked(None, None, str(msg.get("error", "no reason given")))

    def _gone(self) -> None:
        """The template exited: what it had not answered never will be, and its agents
        die with it (their parent-death signal is SIGTERM; a SIGKILL makes sure). Their
        statuses are not known: they are reported as killed."""
        with self._lock:
            pending, self._pending = self._pending, []
        for proc in pending:
            proc._set_forked(None, None, TEMPLATE_EXITED)
        for proc in list(self._by_pid.values()):
            with contextlib.suppress(OSError):  # ProcessLookupError: already gone
                proc.send_signal(signal.SIGKILL)
            proc._set_exit(-signal.SIGKILL)
        self._by_pid.clear()


@contextlib.contextmanager
def _no_traceback() -> Iterator[None]:
    try:
        yield
    except ImportError as exc:
        print(
            f"platoon-agent-template: error: cannot import the agents' stack: {exc}",
            file=sys.stderr,
        )
        raise SystemExit(EXIT_RUNTIME) from None


def main(args: list[str] | None = None) -> int:
    """``python -m platoon.tools.launch.template --fd N`` (started by the launcher)."""
    parser = argparse.ArgumentParser(prog="platoon-agent-template")
    parser.add_argument("--fd", type=int, required=True, help="the launcher's socket")
    ns = parser.parse_args(args)
    enable_stack_dumps()  # inherited by every agent it forks
    enable_zenoh_log()  # so is Zenoh's log, written to each agent's stdout
    with _no_traceback():
        return serve_template(ns.fd)


if __name__ == "__main__":
    sys.exit(main())
