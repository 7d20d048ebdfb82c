"""The Python API: what ``import platoon`` offers a script or a notebook.

>>> import platoon
>>> scenario = platoon.load_scenario("scenarios/paper-5.2-formation-case2-printed.toml")
>>> result = platoon.run(scenario, in_process=True, out="out/case2")  # doctest: +SKIP
>>> result.summary.robots["f1"].final_position_error  # doctest: +SKIP

``docs/api.md`` walks through a session; its examples are run by the tests.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from platoon.protocol.constants import (
    DEFAULT_DEADLINE_S,
    DEFAULT_HOLD_S,
    DEFAULT_POLICY,
    DEFAULT_STARTUP_TIMEOUT_S,
)
from platoon.protocol.errors import ScenarioError
from platoon.protocol.scenario import Scenario, load_scenario, parse_design, parse_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.launch import DEFAULT_AGENT_START
from platoon.tools.launch.launcher import LaunchOptions
from platoon.tools.runner import execute
from platoon.tools.verdict.records import Check, RobotSummary, Summary

if TYPE_CHECKING:
    # Imported when used: the LMI stack (cvxpy) and the log session's (the in-process
    # loop's SciPy) would delay every `platoon run` by a second (docs/performance.md).
    from platoon.agents.lmi import GainResult
    from platoon.tools.log.reader import LogFile
    from platoon.tools.log.session import RecordedRun

__all__ = [
    "Check",
    "LogSession",
    "RobotSummary",
    "RunResult",
    "Summary",
    "design",
    "load_scenario",
    "open_log",
    "run",
]

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class RunResult:
    """What :func:`run` produced.

    Attributes
    ----------
    summary : Summary
        The run's results and checks (``summary.json``).
    trajectory : Trajectory
        States, commands and errors per tick (``trajectory.npz``).
    out_dir : Path
        Where the run wrote its files.
    files : list of Path
        ``summary.json``, ``trajectory.npz`` and the figures (a distributed run also
        leaves ``session.mcap``, ``world.json``, ``recorder.json`` and ``logs/`` in
        ``out_dir``).
    """

    summary: Summary
    trajectory: Trajectory
    out_dir: Path
    files: list[Path]

    @property
    def passed(self) -> bool:
        """Whether the verdict is PASSED (docs/verdicts.md)."""
        return self.summary.passed

    @property
    def verdict(self) -> str:
        """``"PASSED"``, ``"FAILED"`` or ``"NOT VERIFIED"`` (docs/verdicts.md)."""
        return self.summary.verdict

    @property
    def log(self) -> Path | None:
        """The session log of a recorded distributed run, else None."""
        path = self.out_dir / "session.mcap"
        distributed = self.summary.mode == "distributed"
        return path if distributed and path.exists() else None


def run(
    scenario: Scenario | PathLike,
    *,
    in_process: bool = False,
    out: PathLike | None = None,
    seed: int | None = None,
    noise_free: bool = False,
    plots: bool = False,
    record: bool = True,
    clock: str = "lockstep",
    policy: str = DEFAULT_POLICY,
    hold_s: float = DEFAULT_HOLD_S,
    deadline_s: float = DEFAULT_DEADLINE_S,
    startup_timeout_s: float = DEFAULT_STARTUP_TIMEOUT_S,
    run_id: str | None = None,
    listen: str | None = None,
    secure: PathLike | None = None,
    agent_commands: Mapping[str, str] | None = None,
    progress: bool = False,
    view: tuple[str, int] | None = None,
    view_wait: bool = False,
    status: Callable[[str], None] | None = None,
    agent_start: str = DEFAULT_AGENT_START,
) -> RunResult:
    """Run a scenario, as ``platoon run`` does (it calls this), and return its results.

    Parameters
    ----------
    scenario : Scenario or path
        A scenario file, or a loaded :class:`Scenario`. A distributed run starts its
        processes from a file: a loaded scenario is run from its file if it is unchanged,
        else from its TOML text written to ``out/scenario.toml``.
    in_process : bool
        Run the reference loop in this process instead of a world and one agent process
        per robot on a Zenoh bus (the two are bit-identical in lockstep).
    out : path, optional
        Output directory [default: ``out/<scenario name>``].
    seed : int, optional
        Override the scenario's seed.
    noise_free : bool
        Turn every sensor's noise off.
    plots : bool
        Also draw the figures into ``out/plots/``.
    record : bool
        Distributed: record the bus to ``out/session.mcap``.
    clock : {"lockstep", "realtime"}
        Distributed: the world's clock.
    policy, hold_s
        What a robot without a fresh command gets, and for how long it holds.
    deadline_s, startup_timeout_s
        Distributed: wall seconds to wait for a tick's commands, and for every agent.
    run_id, listen, secure
        Distributed: the run id of the bus keys [default: ``<name>-<random>``], where the
        world listens [default: a free port on 127.0.0.1], and the credentials directory
        of ``--secure`` (docs/security.md).
    agent_commands : mapping, optional
        Distributed: robot id → a command to start instead of our agent for that robot,
        with ``{robot}``, ``{run}``, ``{connect}`` and ``{scenario}`` substituted
        (``--agent-command``, docs/controllers.md).
    progress : bool
        Show a progress bar on a terminal (in-process runs).
    view : (host, port), optional
        Distributed: serve the run live to the Foxglove app at ``ws://host:port``
        (``--view``, docs/view.md); port 0 picks a free one.
    view_wait : bool
        With ``view``: start the agents (so tick 0) only once a Foxglove client has
        subscribed, bounded by ``startup_timeout_s`` (``--view-wait``).
    status : callable, optional
        Distributed: called with the launcher's status lines (the view's address).
    agent_start : {"fork", "exec"}
        Distributed: fork our agents from one template process that imported the
        numerical stack once (the default, a faster start), or start each from scratch
        as ``platoon agent`` (``--agent-start``, docs/performance.md).

    Returns
    -------
    RunResult

    Raises
    ------
    platoon.protocol.errors.ScenarioError
        The scenario or an argument is invalid (the message names it).
    platoon.protocol.errors.PlatoonError
        The run failed (a design, the step contract, a child process); the subclasses
        are listed in docs/cli.md with the exit status the command line gives them.
    """
    if in_process and secure is not None:
        raise ScenarioError("--secure secures the bus, and --in-process has none")
    if in_process and agent_commands:
        raise ScenarioError("--agent-command starts a process, and --in-process starts none")
    if in_process and view is not None:
        raise ScenarioError("--view watches the bus, and --in-process has none")
    out_dir = None if out is None else Path(out)
    source: Path | Scenario = scenario if isinstance(scenario, Scenario) else Path(scenario)
    launch = None
    if not in_process:
        source = _scenario_path(scenario, out_dir)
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
            record=record,
            secure=None if secure is None else Path(secure),
            agent_commands=tuple((agent_commands or {}).items()),
            view=view,
            view_wait=view_wait,
            status=status,
            agent_start=agent_start,
        )
    outputs = execute(
        source,
        out_dir=out_dir,
        seed=seed,
        noise_free=noise_free,
        plots=plots,
        launch=launch,
        policy=policy,
        hold_s=hold_s,
        progress=progress,
    )
    return RunResult(
        summary=outputs.summary,
        trajectory=outputs.trajectory,
        out_dir=outputs.out_dir,
        files=outputs.files,
    )


def _scenario_path(scenario: Scenario | PathLike, out_dir: Path | None) -> Path:
    """The file to run ``scenario`` from (see :func:`run`)."""
    if not isinstance(scenario, Scenario):
        return Path(scenario)
    source = Path(scenario.source)
    if source.is_file() and load_scenario(source) == scenario:
        return source
    if parse_scenario(scenario.text, str(source)) != scenario:
        raise ScenarioError(
            f"{source}: this Scenario was changed in memory and its TOML text no longer says "
            "what it is; write the TOML to a file, or pass seed= and noise_free= to run()"
        )
    target = (out_dir if out_dir is not None else Path("out") / scenario.name) / "scenario.toml"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(scenario.text)
    return target


def design(method: str, *, delta_e: float | None = None, **params: Any) -> GainResult:
    """Solve one LMI design, or certify a gain, as a robot's ``design`` table would.

    Parameters
    ----------
    method : {"decay", "input-bound", "noise", "gain"}
        The design (theory.md §3); ``"gain"`` takes ``K`` and certifies it.
    delta_e : float, optional
        ``Δ_e = max ‖δ‖²`` of the noise, for the steady-state bound of a noise design.
    **params
        The design table's other fields (``alpha``, ``eta``, ``mu1``, ``mu2``, ``b``,
        ``margin``, ``K``), validated exactly as in a scenario file.

    Returns
    -------
    platoon.agents.lmi.GainResult
        ``K``, ``P`` and the certificate.

    Raises
    ------
    platoon.protocol.errors.ScenarioError
        A parameter is missing, unknown or out of range (the message names it).
    platoon.protocol.errors.DesignError
        The LMIs are infeasible or the solver failed.
    """
    from platoon.agents.lmi import design_from_spec

    spec = parse_design({"method": method, **params})
    return design_from_spec(spec, delta_e=delta_e)


@dataclass(frozen=True)
class LogSession:
    """A recorded session (``session.mcap``), as :func:`open_log` reads it.

    Attributes
    ----------
    file : LogFile
        The file's records: metadata, attachments and every message.
    recorded : RecordedRun
        The decoded run: its scenario, and per robot its measurements, commands, states
        and gains, and the run's events and faults.
    """

    file: LogFile
    recorded: RecordedRun

    @property
    def scenario(self) -> Scenario:
        """The scenario the session ran."""
        return self.recorded.scenario

    @property
    def complete(self) -> bool:
        """False for a file its recorder did not finish (salvaged up to its last record)."""
        return self.file.complete

    def trajectory(self) -> Trajectory:
        """The true states and the applied and requested commands, per tick."""
        return self.recorded.trajectory()

    def check(self) -> Summary:
        """The run's metrics, checks and verdict, recomputed from the log alone.

        What ``platoon check FILE`` prints (docs/verdicts.md); for a run made by
        ``platoon run`` its checks and verdict equal the run's own.
        """
        from platoon.tools.log.check import summarise_log

        return summarise_log(self.recorded)


def open_log(path: PathLike) -> LogSession:
    """Open a session log written by ``platoon record`` (or ``platoon run``).

    Raises
    ------
    platoon.tools.log.reader.LogError
        The file is missing, not MCAP, or not a platoon log.
    """
    from platoon.tools.log.reader import open_log as _open_log
    from platoon.tools.log.session import load_run

    log = _open_log(Path(path))
    return LogSession(file=log, recorded=load_run(log))
