"""The ``platoon`` command line.

Every error a user can cause ends as one line on stderr and a documented exit
status (docs/cli.md), never a traceback:

====  ==========================================================
0     success; every guarantee check passed
1     a guarantee check failed (``run``), or a gain did not certify (``design --verify-gain``)
2     bad input: a bad scenario file, flag or value
3     an LMI design is infeasible or its solver failed
4     the run itself failed (a step-contract violation, the abort policy, a failed child)
5     start-up timed out (the message names the missing agents), or no world answered
6     the bus could not be opened (port in use, endpoint unreachable)
7     an agent lost its world before the end of the run
130   interrupted (Ctrl-C or SIGTERM); every child process has been stopped
====  ==========================================================
"""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn

import click

from protocol.constants import (
    DEFAULT_DEADLINE_S,
    DEFAULT_HOLD_S,
    DEFAULT_POLICY,
    DEFAULT_STARTUP_TIMEOUT_S,
)
from protocol.errors import (
    DesignError,
    DesignParameterError,
    PlatoonError,
    ScenarioError,
    StepContractError,
)
from protocol.scenario import Scenario
from tools.children import die_with_parent
from tools.options import (
    connect_option,
    connect_timeout_option,
    default_endpoint,
    secure_option,
)

__all__ = ["main"]

EXIT_OK = 0
EXIT_CHECKS_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DESIGN = 3
EXIT_RUNTIME = 4
EXIT_TIMEOUT = 5
EXIT_BUS = 6
EXIT_WORLD_LOST = 7
EXIT_INTERRUPTED = 130


def _fail(message: str, status: int) -> NoReturn:
    click.echo(f"platoon: error: {message}", err=True)
    sys.exit(status)


def _exit_status(exc: PlatoonError) -> int:
    from agents.process import WorldLost
    from protocol.discovery import NoWorld
    from world.actuator import PolicyAbort
    from world.process import StartupTimeout, WorldFailure

    if isinstance(exc, DesignParameterError):
        return EXIT_BAD_INPUT
    if isinstance(exc, DesignError):
        return EXIT_DESIGN
    if isinstance(exc, (StartupTimeout, NoWorld)):
        return EXIT_TIMEOUT
    if isinstance(exc, WorldLost):
        return EXIT_WORLD_LOST
    if isinstance(exc, (StepContractError, WorldFailure, PolicyAbort)):
        return EXIT_RUNTIME
    return EXIT_BAD_INPUT


def _zenoh_message(exc: Exception) -> str:
    """Zenoh's error text without its Rust source location."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return re.sub(r" at /\S+\.rs:\d+\.?", "", text).strip()


@contextlib.contextmanager
def bus_process_errors(prefix: str) -> Iterator[None]:
    """Turn the errors of a bus process (world, agent, recorder) into one line and a status.

    PlatoonError → its documented status; a Zenoh error (port in use, endpoint unreachable)
    → 6; an OS error (e.g. a full disk) → 4; Ctrl-C → 130.
    """
    import zenoh

    try:
        yield
    except PlatoonError as exc:
        _fail(f"{prefix}{exc}", _exit_status(exc))
    except zenoh.ZError as exc:
        _fail(f"{prefix}bus: {_zenoh_message(exc)}", EXIT_BUS)
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        _fail(f"{prefix}{where}{exc.strerror or exc}", EXIT_RUNTIME)
    except KeyboardInterrupt:
        _fail(f"{prefix}interrupted", EXIT_INTERRUPTED)


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(name)s: %(levelname)s: %(message)s",
        stream=sys.stderr,
    )


def _scenario_with_overrides(path: Path, seed: int | None, noise_free: bool) -> Scenario:
    from protocol.scenario import load_scenario

    scenario = load_scenario(path)
    if seed is not None or noise_free:
        scenario = scenario.with_overrides(seed=seed, noise_free=noise_free)
    return scenario


class _LazyGroup(click.Group):
    """A group that imports a command's module only when that command is used.

    ``platoon agent`` and ``platoon world`` start once per robot and per run: they do not
    pay for the imports of ``export``, ``replay`` or ``bench`` (docs/performance.md).
    """

    def __init__(self, *args: Any, lazy: dict[str, str], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._lazy = lazy

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self._lazy})

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in self._lazy and name not in self.commands:
            self.add_command(importlib.import_module(self._lazy[name]).command, name)
        return super().get_command(ctx, name)


# Commands defined in their own modules, by name: one line each.
_LAZY_COMMANDS = {
    "replay": "tools.replay_bus",
    "export": "tools.export",
    "fault": "tools.fault_cmd",
    "sweep": "tools.sweep",
    "certs": "tools.certs_cmd",
    "bench": "tools.bench",
}


@click.group(
    cls=_LazyGroup,
    lazy=_LAZY_COMMANDS,
    context_settings={"help_option_names": ["-h", "--help"]},
)
@click.version_option(package_name="platoon")
def cli() -> None:
    """Simulate and control platoons of wheeled mobile robots (LMI designs)."""


_CLOCK = click.Choice(["lockstep", "realtime"])
_POLICY = click.Choice(["hold-brake", "abort"])


def _runtime_options(f: Any) -> Any:
    """Options shared by ``run`` (distributed) and ``world``."""
    f = click.option(
        "--hold",
        "hold_s",
        type=click.FloatRange(min=0.0),
        default=DEFAULT_HOLD_S,
        show_default=True,
        help="Sim seconds a robot without commands holds its last one before braking.",
    )(f)
    f = click.option(
        "--policy",
        type=_POLICY,
        default=DEFAULT_POLICY,
        show_default=True,
        help="What a robot gets when its agent is lost or late.",
    )(f)
    f = click.option(
        "--startup-timeout",
        "startup_timeout_s",
        type=click.FloatRange(min=0.0, min_open=True),
        default=DEFAULT_STARTUP_TIMEOUT_S,
        show_default=True,
        help="Wall seconds to wait for every agent.",
    )(f)
    f = click.option(
        "--deadline",
        "deadline_s",
        type=click.FloatRange(min=0.0, min_open=True),
        default=DEFAULT_DEADLINE_S,
        show_default=True,
        help="Lockstep: wall seconds to wait for a tick's commands.",
    )(f)
    f = click.option(
        "--clock", type=_CLOCK, default="lockstep", show_default=True, help="Lockstep or realtime."
    )(f)
    return f


def _override_options(f: Any) -> Any:
    f = click.option(
        "--noise-free",
        is_flag=True,
        help="Turn every sensor's noise off (enables the decay checks).",
    )(f)
    f = click.option(
        "--seed", type=click.IntRange(min=0), default=None, help="Override the scenario's seed."
    )(f)
    return f


@cli.command()
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--in-process",
    "in_process",
    is_flag=True,
    help="Run world and agents in this process (the reference run).",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output directory [default: out/<scenario name>].",
)
@_override_options
@_runtime_options
@click.option(
    "--run", "run_id", default=None, help="Run id for the bus keys [default: <name>-<random>]."
)
@click.option(
    "--listen",
    default=None,
    metavar="ENDPOINT",
    help="Where the world listens [default: a free port on 127.0.0.1].",
)
@click.option(
    "--no-record", is_flag=True, help="Distributed: do not record the bus to DIR/session.mcap."
)
@secure_option
@click.option("--no-plots", is_flag=True, help="Skip the PNG figures.")
@click.option(
    "--allow-failed-checks", is_flag=True, help="Exit 0 even when a guarantee check fails."
)
@click.option("--quiet", "-q", is_flag=True, help="Print only the final line.")
def run(
    scenario: Path,
    in_process: bool,
    out_dir: Path | None,
    seed: int | None,
    noise_free: bool,
    clock: str,
    deadline_s: float,
    startup_timeout_s: float,
    policy: str,
    hold_s: float,
    run_id: str | None,
    listen: str | None,
    no_record: bool,
    secure: Path | None,
    no_plots: bool,
    allow_failed_checks: bool,
    quiet: bool,
) -> None:
    """Run SCENARIO and write summary.json, trajectory.npz and plots to --out.

    By default the world and one agent per robot run as separate processes on a Zenoh
    bus; --in-process runs the reference loop in this process instead.
    """
    from tools.launcher import LaunchError, LaunchOptions
    from tools.run_cmd import run_scenario

    try:
        if in_process and secure is not None:
            _fail("--secure secures the bus, and --in-process has none", EXIT_BAD_INPUT)
        if in_process:
            passed = run_scenario(
                scenario,
                out_dir=out_dir,
                seed=seed,
                noise_free=noise_free,
                plots=not no_plots,
                quiet=quiet,
                policy=policy,
                hold_s=hold_s,
            )
        else:
            launch = LaunchOptions(
                out_dir=Path("."),
                clock=clock,
                run_id=run_id,
                listen=listen,
                seed=seed,
                noise_free=noise_free,
                deadline_s=deadline_s,
                startup_timeout_s=startup_timeout_s,
                policy=policy,
                hold_s=hold_s,
                record=not no_record,
                secure=secure,
            )
            passed = run_scenario(
                scenario,
                out_dir=out_dir,
                seed=seed,
                noise_free=noise_free,
                plots=not no_plots,
                quiet=quiet,
                launch=launch,
            )
    except LaunchError as exc:
        _fail(str(exc), exc.status if exc.status > 0 else EXIT_RUNTIME)
    except PlatoonError as exc:
        _fail(str(exc), _exit_status(exc))
    except KeyboardInterrupt:
        _fail("interrupted; every child process was stopped", EXIT_INTERRUPTED)
    if not passed and not allow_failed_checks:
        sys.exit(EXIT_CHECKS_FAILED)


@cli.command()
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--listen",
    "listen",
    multiple=True,
    metavar="ENDPOINT",
    help="Endpoint to listen on (repeatable) [default: tcp/127.0.0.1:7447, or "
    "tls/127.0.0.1:7447 with --secure].",
)
@click.option(
    "--mode",
    type=click.Choice(["peer", "router"]),
    default=None,
    help="Zenoh mode of the world's session (agents connect to it as clients) "
    "[default: peer; router with --secure].",
)
@secure_option
@click.option(
    "--run", "run_id", default="default", show_default=True, help="Run id for the bus keys."
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write trajectory.npz and world.json here.",
)
@_override_options
@_runtime_options
@click.option("--expect-recorder", is_flag=True, help="Wait for `platoon record` before tick 0.")
@click.option(
    "--process-faults",
    is_flag=True,
    help="A launcher carries out process faults: it reads 'fault' status lines and "
    "acknowledges them on stdin (set by `platoon run`).",
)
@click.option("--verbose", "-v", is_flag=True, help="Log every event to stderr.")
def world(
    scenario: Path,
    listen: tuple[str, ...],
    mode: str | None,
    secure: Path | None,
    run_id: str,
    out_dir: Path | None,
    seed: int | None,
    noise_free: bool,
    clock: str,
    deadline_s: float,
    startup_timeout_s: float,
    policy: str,
    hold_s: float,
    expect_recorder: bool,
    process_faults: bool,
    verbose: bool,
) -> None:
    """Serve SCENARIO's world on the bus: integrate every robot, publish measurements."""

    from protocol.keys import check_run_id
    from tools.zconfig import hub_config
    from world.process import WorldOptions, serve

    die_with_parent()
    _setup_logging(verbose)
    with bus_process_errors(""):
        check_run_id(run_id)
        scen = _scenario_with_overrides(scenario, seed, noise_free)
        conf = hub_config(
            list(listen) or [default_endpoint(secure)],
            mode=mode or ("router" if secure else "peer"),
            secure=secure,
            run=run_id,
            robots=[r.id for r in scen.robots],
        )
        opts = WorldOptions(
            run=run_id,
            clock=clock,
            deadline_s=deadline_s,
            startup_timeout_s=startup_timeout_s,
            policy=policy,
            hold_s=hold_s,
            out_dir=out_dir,
            seed=seed,
            noise_free=noise_free,
            expect_recorder=expect_recorder,
            process_faults=process_faults,
        )
        serve(conf, scen, opts, status=lambda word: click.echo(f"platoon-world {run_id}: {word}"))


@cli.command()
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path), required=False)
@click.option("--robot", required=True, help="Id of the robot this agent controls.")
@connect_option
@connect_timeout_option
@secure_option
@click.option("--run", "run_id", default=None, help="Run id [default: the only run that answers].")
@_override_options
@click.option(
    "--fetch-timeout",
    "fetch_timeout_s",
    type=click.FloatRange(min=0.0, min_open=True),
    default=30.0,
    show_default=True,
    help="Wall seconds to wait for the world's scenario.",
)
@click.option("--verbose", "-v", is_flag=True, help="Log to stderr.")
def agent(
    scenario: Path | None,
    robot: str,
    connect: tuple[str, ...],
    connect_timeout_s: float,
    secure: Path | None,
    run_id: str | None,
    seed: int | None,
    noise_free: bool,
    fetch_timeout_s: float,
    verbose: bool,
) -> None:
    """Control one robot: solve its gains, then answer every measurement with (a, omega).

    Without SCENARIO the agent fetches the scenario from the world.
    """

    from agents.process import AgentOptions, serve
    from tools.security import robot_identity
    from tools.zconfig import client_config

    die_with_parent()
    _setup_logging(verbose)
    with bus_process_errors(f"agent {robot}: "):
        scen = None if scenario is None else _scenario_with_overrides(scenario, seed, noise_free)
        identity = None if secure is None else robot_identity(robot)
        conf = client_config(
            list(connect) or [default_endpoint(secure)],
            timeout_s=connect_timeout_s,
            secure=secure,
            identity=identity,
        )
        opts = AgentOptions(robot=robot, run=run_id, fetch_timeout_s=fetch_timeout_s)
        serve(conf, opts, scen, status=lambda word: click.echo(f"platoon-agent {robot}: {word}"))


@cli.command()
@click.option("--run", "run_id", required=True, help="Run id to record.")
@click.option(
    "-o",
    "--output",
    "output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="The MCAP file to write.",
)
@connect_option
@connect_timeout_option
@secure_option
@click.option(
    "--stats",
    "stats_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the per-key counts and gaps to this JSON file.",
)
@click.option(
    "--fetch-timeout",
    "fetch_timeout_s",
    type=click.FloatRange(min=0.0, min_open=True),
    default=30.0,
    show_default=True,
    help="Wall seconds to wait for the world's scenario.",
)
@click.option("--verbose", "-v", is_flag=True, help="Log to stderr.")
def record(
    run_id: str,
    output: Path,
    connect: tuple[str, ...],
    connect_timeout_s: float,
    secure: Path | None,
    stats_path: Path | None,
    fetch_timeout_s: float,
    verbose: bool,
) -> None:
    """Record run --run's bus traffic to an MCAP file until the world leaves (or Ctrl-C)."""

    from protocol.keys import check_run_id
    from tools.recorder import record as run_recorder
    from tools.security import RECORDER
    from tools.zconfig import client_config

    die_with_parent()
    _setup_logging(verbose)
    with bus_process_errors("record: "):
        check_run_id(run_id)
        conf = client_config(
            list(connect) or [default_endpoint(secure)],
            timeout_s=connect_timeout_s,
            secure=secure,
            identity=RECORDER,
        )
        stats = run_recorder(
            conf,
            run_id,
            output,
            stats_path=stats_path,
            fetch_timeout_s=fetch_timeout_s,
            status=lambda word: click.echo(f"platoon-record {run_id}: {word}"),
        )
    click.echo(
        f"platoon-record {run_id}: {stats['total_messages']} messages on "
        f"{len(stats['messages'])} keys, {stats['total_gaps']} lost (sequence gaps) -> {output}"
    )


@cli.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
def info(file: Path, as_json: bool) -> None:
    """Describe a session log: run, scenario, channels (count, rate, gaps), events."""
    from tools.info_cmd import describe, print_info

    try:
        data = describe(file)
    except PlatoonError as exc:
        _fail(str(exc), _exit_status(exc))
    if as_json:
        click.echo(json.dumps(data))
    else:
        print_info(data)


@cli.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Directory for the PNG figures.",
)
def plot(file: Path, out_dir: Path) -> None:
    """Draw the run's figures (as `platoon run` does) from a session log alone."""
    from tools.logfile import open_log
    from tools.logrun import load_run
    from tools.plots import make_plots

    try:
        rec = load_run(open_log(file))
        traj = rec.trajectory()
        eta = {r: g.certificate.get("eta") for r, g in rec.gains.items()}
        sigma = {r.id: r.sigma for r in rec.scenario.robots if not r.is_leader}
        written = make_plots(traj, out_dir, title=rec.scenario.name, eta=eta, sigma=sigma)
    except PlatoonError as exc:
        _fail(str(exc), _exit_status(exc))
    except OSError as exc:
        _fail(f"plot: {exc.filename or out_dir}: {exc.strerror or exc}", EXIT_RUNTIME)
    note = "" if rec.log.complete else " (from a salvaged file)"
    click.echo(f"wrote {len(written)} figures to {out_dir}{note}")


@cli.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where the new run goes [default: <FILE's folder>/rerun].",
)
def rerun(file: Path, out_dir: Path | None) -> None:
    """Run a log's scenario and seed again (lockstep) and compare the new log with it."""
    from tools.launcher import LaunchError
    from tools.rerun import rerun as do_rerun

    target = out_dir if out_dir is not None else file.parent / "rerun"
    try:
        result = do_rerun(file, target)
    except LaunchError as exc:
        _fail(str(exc), exc.status if exc.status > 0 else EXIT_RUNTIME)
    except PlatoonError as exc:
        _fail(str(exc), _exit_status(exc))
    except KeyboardInterrupt:
        _fail("interrupted; every child process was stopped", EXIT_INTERRUPTED)
    n = sum(result.compared.values())
    if result.identical:
        click.echo(
            f"identical: {n} messages compared on {len(result.compared)} keys; "
            f"new log {result.new_log}"
        )
        return
    if not result.differences:
        _fail(
            "rerun: nothing to compare: the logs hold no meas, cmd or state messages", EXIT_RUNTIME
        )
    for line in result.differences[:20]:
        click.echo(f"differs: {line}")

    click.echo(f"DIFFERENT: {len(result.differences)} differences; new log {result.new_log}")
    sys.exit(EXIT_CHECKS_FAILED)


def _parse_gain(text: str) -> list[list[float]]:
    """``KP,KV`` → the paper's structured K, or 8 numbers → K row by row."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers") from None
    if len(values) == 2:
        kp, kv = values
        return [[kp, 0.0, kv, 0.0], [0.0, kp, 0.0, kv]]
    if len(values) == 8:
        return [values[:4], values[4:]]
    raise click.BadParameter(
        f"expected KP,KV (2 numbers) or the 8 entries of K row by row, got {len(values)}"
    )


@cli.command()
@click.option(
    "--method",
    type=click.Choice(["decay", "input-bound", "noise"]),
    default=None,
    help="Design method (theory.md §3).",
)
@click.option(
    "--verify-gain",
    "verify",
    default=None,
    metavar="KP,KV",
    help="Certify an explicit gain instead: KP,KV or the 8 entries of K.",
)
@click.option(
    "--alpha",
    type=float,
    default=None,
    help="Decay rate of V (Theorem 1); ||e|| decays at alpha/2.",
)
@click.option("--eta", type=float, default=None, help="Bound on ||K e|| (Theorem 2).")
@click.option("--mu1", type=float, default=None, help="Position-error box half-width (Theorem 2).")
@click.option("--mu2", type=float, default=None, help="Velocity-error box half-width (Theorem 2).")
@click.option("--b", "b", type=float, default=None, help="Noise weight b of Lemma 1.")
@click.option(
    "--delta-e",
    type=float,
    default=None,
    help="Noise bound Delta_e = max ||delta||^2, for the error bound.",
)
@click.option("--margin", type=float, default=None, help="Strictness margin of the LMIs.")
@click.option(
    "--json", "as_json", is_flag=True, help="Print one JSON object with K, P and certificate."
)
def design(
    method: str | None,
    verify: str | None,
    alpha: float | None,
    eta: float | None,
    mu1: float | None,
    mu2: float | None,
    b: float | None,
    delta_e: float | None,
    margin: float | None,
    as_json: bool,
) -> None:
    """Solve an LMI design, or certify a gain, and print K, P and the certificate."""
    from tools.design_cmd import run_design

    try:
        K = _parse_gain(verify) if verify is not None else None
        result = run_design(
            method=method,
            K=K,
            alpha=alpha,
            eta=eta,
            mu1=mu1,
            mu2=mu2,
            b=b,
            delta_e=delta_e,
            margin=margin,
        )
    except click.BadParameter as exc:
        _fail(f"--verify-gain: {exc.message}", EXIT_BAD_INPUT)
    except PlatoonError as exc:
        _fail(str(exc), _exit_status(exc))
    data: dict[str, Any] = result.to_dict()
    if as_json:
        click.echo(json.dumps(data))
    else:
        from tools.design_cmd import print_design

        print_design(data)
    if verify is not None and not data["certificate"]["certified"]:
        sys.exit(EXIT_CHECKS_FAILED)


def main() -> None:
    """Console-script entry point."""
    try:
        cli(standalone_mode=True)
    except ScenarioError as exc:  # pragma: no cover - commands catch their own
        _fail(str(exc), EXIT_BAD_INPUT)
    except KeyboardInterrupt:
        _fail("interrupted", 130)
