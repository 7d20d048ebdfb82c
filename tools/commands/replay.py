"""``platoon replay FILE``: publish a recorded session onto the bus, or regression-replay
one robot's controller (``--agent``). The replay itself is :mod:`platoon.tools.log.replay`.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import click

from platoon.tools.commands.options import (
    emit,
    json_option,
    setup_logging,
    verbose_option,
    view_address,
    view_options,
)
from platoon.tools.exits import (
    EXIT_BAD_INPUT,
    EXIT_CHECKS_FAILED,
    EXIT_INTERRUPTED,
    EXIT_TIMEOUT,
    exit_on_error,
    fail,
)
from platoon.tools.launch.children import die_with_parent
from platoon.tools.log.replay import (
    Control,
    Plan,
    Progress,
    ReplayResult,
    fresh_run_id,
    plan_replay,
    play,
    qos_for,
    summary_line,
    wait_for_subscribers,
)
from platoon.tools.log.selection import SelectionError, window_ns

if TYPE_CHECKING:
    import contextlib

    import zenoh

    from platoon.tools.view.process import ViewProcess

log = logging.getLogger("platoon.replay")

__all__ = ["command"]


@dataclass(frozen=True)
class _Replay:
    """What ``platoon replay FILE`` (without ``--agent``) was asked to do, once checked."""

    file: Path
    rate: float
    loop: bool
    start_s: float | None
    end_s: float | None
    include: tuple[str, ...]
    exclude: tuple[str, ...]
    run_id: str | None
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    wait_subscribers: int
    wait_timeout_s: float
    as_json: bool
    view_at: tuple[str, int] | None

    @property
    def hub_endpoints(self) -> list[str]:
        """Where the replay listens as the hub (without ``--connect``)."""
        from platoon.tools.bus.endpoints import DEFAULT_ENDPOINT

        return list(self.listen) or [DEFAULT_ENDPOINT]


def _no_start(ok: bool, missing: str, timeout_s: float, ctl: Any) -> ReplayResult | None:
    """None to go on; the stopped result after Ctrl-C; else fail: the wait timed out."""
    if ok:
        return None
    if ctl.stop:
        return ReplayResult(stopped=True)
    fail(f"replay: no start after {timeout_s:g} s: {missing}", EXIT_TIMEOUT)


@click.command("replay")
@click.argument("file", type=click.Path(path_type=Path))
@click.option(
    "--rate",
    type=float,
    metavar="R",
    default=1.0,
    show_default=True,
    help="Time scale: 2 plays twice as fast as recorded, 0.5 half as fast (> 0).",
)
@click.option("--loop", is_flag=True, help="Start again after the last message, until stopped.")
@click.option(
    "--start",
    "start_s",
    type=float,
    default=None,
    metavar="S",
    help="First sim second to replay (t >= S).",
)
@click.option(
    "--end",
    "end_s",
    type=float,
    default=None,
    metavar="E",
    help="Last sim second to replay (t <= E).",
)
@click.option(
    "--keys",
    "include",
    multiple=True,
    metavar="GLOB",
    help="Replay only keys (after platoon/<run>/) matching GLOB, e.g. 'state/*' (repeatable).",
)
@click.option(
    "--exclude",
    "exclude",
    multiple=True,
    metavar="GLOB",
    help="Do not replay keys matching GLOB (repeatable).",
)
@click.option(
    "--run",
    "run_id",
    default=None,
    metavar="NEWID",
    help="Run id to publish under; 'same' keeps the recorded one [default: replay-<6 hex>].",
)
@click.option(
    "--connect",
    "connect",
    multiple=True,
    metavar="ENDPOINT",
    help="Publish as a client of the hub at ENDPOINT (repeatable).",
)
@click.option(
    "--listen",
    "listen",
    multiple=True,
    metavar="ENDPOINT",
    help="Be the hub: listen on ENDPOINT (repeatable) [default: tcp/127.0.0.1:7447].",
)
@click.option(
    "--wait-subscribers",
    "wait_subscribers",
    type=int,
    default=0,
    show_default=True,
    metavar="N",
    help="Start only once a subscriber matches (and, for N > 1, N sessions are connected).",
)
@click.option(
    "--wait-timeout",
    "wait_timeout_s",
    type=float,
    metavar="SECONDS",
    default=30.0,
    show_default=True,
    help="Wall seconds to wait for --wait-subscribers.",
)
@click.option(
    "--agent",
    "agent",
    default=None,
    metavar="ID",
    help="Regression replay: feed robot ID's recorded measurements to a fresh controller and "
    "compare its commands with the recorded ones, bit for bit.",
)
@click.option(
    "--in-process",
    "in_process",
    is_flag=True,
    help="With --agent: call the control law in this process instead of a platoon agent.",
)
@click.option(
    "--scenario",
    "scenario_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="With --agent: build the controller from this scenario instead of the recorded one.",
)
@view_options("the replay")
@json_option
@verbose_option
def command(
    file: Path,
    rate: float,
    loop: bool,
    start_s: float | None,
    end_s: float | None,
    include: tuple[str, ...],
    exclude: tuple[str, ...],
    run_id: str | None,
    connect: tuple[str, ...],
    listen: tuple[str, ...],
    wait_subscribers: int,
    wait_timeout_s: float,
    agent: str | None,
    in_process: bool,
    scenario_file: Path | None,
    view: bool,
    view_host: str,
    view_port: int,
    as_json: bool,
    verbose: bool,
) -> None:
    """Publish the messages recorded in FILE (an MCAP log) onto the bus, with their timing.

    Messages are spaced by their recorded sim-time gaps divided by --rate. By default the
    replay listens on tcp/127.0.0.1:7447 (viewers connect to it) and publishes under a
    fresh run id replay-<6 hex>. Liveliness records are not replayed.
    Ctrl-C pauses (Enter resumes) when stdin is a terminal; a second Ctrl-C stops.

    With --agent ID: a regression replay of robot ID's controller (exit 0 when every
    command matches the recording bit for bit, 1 at the first mismatch).
    """

    if agent is not None:
        _regression(file, agent, in_process, scenario_file, as_json)
        return
    if in_process or scenario_file is not None:
        fail("replay: --in-process and --scenario need --agent ID", EXIT_BAD_INPUT)
    view_at = view_address(view, view_host, view_port)

    def bad(message: str) -> None:
        fail(f"replay: {message}", EXIT_BAD_INPUT)

    if not rate > 0 or rate != rate or rate == float("inf"):
        bad(f"--rate must be a finite number > 0, got {rate:g}")
    try:
        window_ns(start_s, end_s)  # the one check of --start/--end (shared with `cat`)
    except SelectionError as exc:
        bad(str(exc))
    if wait_subscribers < 0:
        bad(f"--wait-subscribers must be >= 0, got {wait_subscribers}")
    if not wait_timeout_s > 0:
        bad(f"--wait-timeout must be > 0, got {wait_timeout_s:g}")
    if connect and listen:
        bad("use --connect (join a hub) or --listen (be the hub), not both")
    if connect and wait_subscribers > 1:
        bad("--wait-subscribers > 1 needs --listen: a client sees only its hub's session")

    die_with_parent()
    setup_logging(verbose)
    # From here on SIGINT/SIGTERM only set a flag (checked between the steps below and
    # between messages), so every exit goes through the finally clauses.
    ctl = Control(interactive=sys.stdin is not None and sys.stdin.isatty())
    ctl.install()
    try:
        _command(
            ctl,
            _Replay(
                file=file,
                rate=rate,
                loop=loop,
                start_s=start_s,
                end_s=end_s,
                include=include,
                exclude=exclude,
                run_id=run_id,
                connect=connect,
                listen=listen,
                wait_subscribers=wait_subscribers,
                wait_timeout_s=wait_timeout_s,
                as_json=as_json,
                view_at=view_at,
            ),
        )
    finally:
        ctl.restore()


def _regression(
    file: Path, agent: str, in_process: bool, scenario_file: Path | None, as_json: bool
) -> None:
    """``replay --agent``: run :func:`platoon.tools.log.regression.regress` and report
    the first mismatch.
    """
    from platoon.protocol.scenario import load_scenario
    from platoon.tools.log.regression import regress

    with exit_on_error("replay: "):
        scenario = None if scenario_file is None else load_scenario(scenario_file)
        result = regress(
            file, agent, in_process=in_process, scenario=scenario, scenario_file=scenario_file
        )
    where = "in-process" if in_process else "agent process"
    m = result.mismatch
    if as_json:
        mismatch = None if m is None else {"k": m.k, "expected": m.expected, "got": m.got}
        data = {"robot": agent, "identical": result.identical, "compared": result.compared}
        emit({**data, "mismatch": mismatch}, "", as_json=True)
        if not result.identical:
            sys.exit(EXIT_CHECKS_FAILED)
        return
    if result.identical:
        click.echo(
            f"identical: {result.compared} commands of {agent} ({where}) match the recording "
            "bit for bit"
        )
        return
    if m is None:
        click.echo(f"no command of {agent} could be compared")
    else:
        click.echo(
            f"MISMATCH at tick {m.k} (after {result.compared - 1} identical commands of {agent}, "
            f"{where}):"
        )
        click.echo(f"  expected {m.expected}")
        click.echo(f"  got      {m.got if m.got is not None else 'no reply'}")
    sys.exit(EXIT_CHECKS_FAILED)


def _command(ctl: Control, args: _Replay) -> None:
    """Plan, start the view (``--view``), open the session, publish, report."""
    import contextlib

    import zenoh

    conf, where, plan = _plan(ctl, args)
    stack = contextlib.ExitStack()
    viewer = None
    if args.view_at is not None:
        viewer = _start_view(stack, ctl, plan.run, args, args.view_at)
        args = replace(args, wait_subscribers=max(args.wait_subscribers, 1))
    with stack, exit_on_error("replay: "), zenoh.open(conf) as session:
        result = _publish(session, ctl, plan, where, args, viewer)
    data = {
        "run": plan.run,
        "published": result.published,
        "passes": result.passes,
        "stopped": result.stopped,
        "wall_s": result.wall_s,
        "keys": sorted(result.keys),
    }
    emit(data, summary_line(plan.run, plan, result, args.rate), as_json=args.as_json)
    if result.stopped:
        sys.exit(EXIT_INTERRUPTED)


def _check_stop(ctl: Control) -> None:
    if ctl.stop:
        fail("replay: interrupted before the first message", EXIT_INTERRUPTED)


def _plan(ctl: Control, args: _Replay) -> tuple[zenoh.Config, str, Plan]:
    """The session's config, where it is (for the status line) and the replay plan."""
    from platoon.protocol.errors import PlatoonError
    from platoon.protocol.keys import check_run_id
    from platoon.tools.bus.config import client_config, hub_config
    from platoon.tools.log.reader import open_log

    def bad(message: str) -> NoReturn:
        fail(f"replay: {message}", EXIT_BAD_INPUT)

    try:
        if args.run_id is None:
            run: str | None = fresh_run_id()
        elif args.run_id == "same":
            run = None
        else:
            run = check_run_id(args.run_id)
        if args.connect:
            conf = client_config(list(args.connect))
            where = f"connected to {', '.join(args.connect)}"
        else:
            endpoints = args.hub_endpoints
            conf = hub_config(endpoints)
            where = f"listening on {', '.join(endpoints)}"
        recording = open_log(args.file)
        _check_stop(ctl)
        plan = plan_replay(
            recording.messages,
            run=run,
            start_ns=None if args.start_s is None else round(args.start_s * 1e9),
            end_ns=None if args.end_s is None else round(args.end_s * 1e9),
            include=args.include,
            exclude=args.exclude,
        )
    except PlatoonError as exc:
        bad(str(exc))
    if not plan.items:
        bad(
            f"{args.file}: nothing to replay: no recorded message matches the selection "
            f"({len(recording.messages)} messages, {plan.skipped_alive} liveliness records)"
        )
    _check_stop(ctl)
    log.info(
        "%d messages on %d keys from run(s) %s; skipped %d liveliness records, %d others",
        len(plan.items),
        len(plan.keys),
        ", ".join(plan.recorded_runs),
        plan.skipped_alive,
        plan.skipped_other,
    )
    return conf, where, plan


def _start_view(
    stack: contextlib.ExitStack, ctl: Control, run: str, args: _Replay, view_at: tuple[str, int]
) -> ViewProcess:
    """Start ``platoon view`` on the replay's bus and wait until a client watches.

    Started before this process opens its session (no fork after one is open). The
    replay begins once the view's subscriptions match its publishers (:func:`_publish`).
    """
    from platoon.tools.view.process import ViewFailed, ViewProcess, local_endpoint, view_argv

    bus = args.connect[0] if args.connect else local_endpoint(args.hub_endpoints[0])
    argv = view_argv(run, bus, *view_at, ["--log", str(args.file), "--wait-client"])
    viewer = stack.enter_context(
        ViewProcess(argv, lambda url: click.echo(f"platoon-replay {run}: view: {url}", err=True))
    )
    try:
        viewer.wait_for("serving", args.wait_timeout_s)
        click.echo(
            f"platoon-replay {run}: waiting for a Foxglove client "
            f"(up to --wait-timeout {args.wait_timeout_s:g} s)",
            err=True,
        )
        # The view connects to the bus only once a client watches: then it sees the
        # replay from its first message.
        viewer.wait_for("watched", args.wait_timeout_s, stop=lambda: ctl.stop)
    except ViewFailed as exc:
        stack.close()
        fail(f"replay: {exc}", EXIT_INTERRUPTED if ctl.stop else EXIT_TIMEOUT)
    return viewer


def _publish(
    session: zenoh.Session,
    ctl: Control,
    plan: Plan,
    where: str,
    args: _Replay,
    viewer: ViewProcess | None,
) -> ReplayResult:
    """Declare a publisher per key, wait for the subscribers (and the view), play."""
    from platoon.tools.view.process import ViewFailed

    publishers: dict[str, Any] = {}
    states: dict[str, Any] = {}  # the publishers a view must be subscribed to
    try:
        for key in plan.keys:
            key_class = key.split("/", 3)[2]
            publishers[key] = session.declare_publisher(key, **qos_for(key_class))
            if key_class == "state":
                states[key] = publishers[key]
        result: ReplayResult | None = None
        if args.wait_subscribers > 0:
            n = args.wait_subscribers
            s = "" if n == 1 else "s"
            # With --json, stdout holds only the result; the status line goes to stderr.
            click.echo(
                f"platoon-replay {plan.run}: {where}, waiting for {n} subscriber{s}",
                err=args.as_json,
            )
            result = _no_start(
                *wait_for_subscribers(
                    session, publishers, args.wait_subscribers, args.wait_timeout_s, ctl
                ),
                args.wait_timeout_s,
                ctl,
            )
        if viewer is not None and result is None:
            # Some subscriber of the view's (its events, say) matching is not enough: its
            # subscription to the states is declared just after, and a state put before
            # the hub knows it is not routed to the view (it missed tick 0). So: the view
            # has subscribed (ready), and every state key is matched.
            try:
                viewer.wait_for("ready", args.wait_timeout_s, stop=lambda: ctl.stop)
            except ViewFailed as exc:
                fail(f"replay: {exc}", EXIT_INTERRUPTED if ctl.stop else EXIT_TIMEOUT)
            result = _no_start(
                *wait_for_subscribers(session, states, 1, args.wait_timeout_s, ctl, every=True),
                args.wait_timeout_s,
                ctl,
            )
        if result is None:
            progress = Progress(sys.stderr.isatty(), len(plan.items))
            try:
                result = play(
                    publishers, plan, rate=args.rate, loop=args.loop, ctl=ctl, progress=progress
                )
            finally:
                progress.close()
        if viewer is not None:
            viewer.stop()  # while the bus is up: it takes what is still on its way
        return result
    finally:
        for pub in publishers.values():
            pub.undeclare()
