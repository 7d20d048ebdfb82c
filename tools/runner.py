"""Run a scenario (in-process or distributed) and write its summary, trajectory and plots."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from platoon.protocol.constants import DEFAULT_HOLD_S, DEFAULT_POLICY
from platoon.protocol.progress import WorldProgress
from platoon.protocol.scenario import Scenario, load_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.console import fmt_value, json_safe, wide_console
from platoon.tools.launch.launcher import LaunchOptions
from platoon.tools.launch.launcher import launch as launch_run
from platoon.tools.verdict.records import Summary
from platoon.tools.verdict.status import FAILED, NOT_APPLICABLE, NOT_EVALUATED, PASSED

if TYPE_CHECKING:
    from platoon.tools.inprocess import InProcessRun

__all__ = [
    "RunOutputs",
    "execute",
    "report",
    "summarise_in_process",
    "verdict_lines",
    "write_outputs",
]


def summarise_in_process(result: InProcessRun) -> Summary:
    """The summary of an in-process run."""
    from platoon.tools.verdict.summary import DesignInfo, build_summary

    designs = {
        rid: DesignInfo(
            method=c.design.method,
            K=c.design.K,
            P=c.design.P,
            certificate=c.design.certificate.to_dict(),
            law=c.law.declared_law,
        )
        for rid, c in result.controllers.items()
    }
    sats = {rid: result.world.saturations(rid).to_dict() for rid in result.world.robot_ids}
    return build_summary(
        result.scenario,
        result.trajectory,
        designs,
        sats,
        mode="in-process",
        wall_time=result.wall_time,
        faults=result.faults,
        extra={"design_time": result.design_time},
    )


def write_outputs(
    scenario: Scenario, traj: Trajectory, summary: Summary, out_dir: Path, *, plots: bool
) -> list[Path]:
    """Write ``summary.json``, ``trajectory.npz``, ``report.html`` and (optionally) the figures.

    The figures are ``plots/*.png`` and ``plots/*.svg``; without ``plots`` the report has
    no figures either (``platoon report DIR`` draws them later). A distributed run's
    ``world.json``, already in ``out_dir``, gives the report its events.
    """
    from platoon.tools.report.html import REPORT_NAME, load_dir, write_report

    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "summary.json", out_dir / "trajectory.npz"]
    written[0].write_text(
        json.dumps(json_safe(summary.to_dict()), indent=2, allow_nan=False) + "\n"
    )
    traj.save(written[1])
    if plots:
        from platoon.tools.report.plots import make_plots

        eta = {rid: r.eta for rid, r in summary.robots.items()}
        sigma = {r.id: r.sigma for r in scenario.robots if not r.is_leader}
        limits = (scenario.limits.accel, scenario.limits.omega)
        written += make_plots(
            traj, out_dir / "plots", title=scenario.name, eta=eta, sigma=sigma, limits=limits
        )
    # From the files just written, as `platoon report DIR` reads them: the same page.
    record = load_dir(out_dir)
    written.append(
        write_report(out_dir / REPORT_NAME, record, verdict_lines(record.summary), figures=plots)
    )
    return written


_RESULT = {
    PASSED: "[green]pass[/]",
    FAILED: "[red]FAIL[/]",
    NOT_EVALUATED: "[yellow]not evaluated[/]",
    NOT_APPLICABLE: "[dim]not applicable[/]",
}


def print_summary(summary: Summary, console: Console) -> None:
    """Print the per-robot metrics and the checks as tables."""
    robots = Table(
        title=f"{summary.scenario} — seed {summary.seed}, {summary.ticks} ticks, "
        + (f"{summary.wall_time:.2f} s wall" if summary.mode != "log" else "from its log")
    )
    for col in (
        "robot",
        "role",
        "method",
        "K (kp, kv)",
        "final |e_p| (m)",
        "steady |e_p| (m)",
        "max |Ke| (m/s²)",
        "eta (m/s²)",
        "noise bound (|e|)",
        "saturations (ticks)",
    ):
        robots.add_column(col)
    for rid, r in summary.robots.items():
        K = r.K
        robots.add_row(
            rid,
            r.role,
            r.design.method,
            f"{fmt_value(K[0][0])}, {fmt_value(K[0][2])}",
            fmt_value(r.final_position_error),
            fmt_value(r.steady_state_position_error),
            fmt_value(r.max_feedback_norm),
            fmt_value(r.eta),
            fmt_value(r.noise_bound),
            str(r.saturations.total),
        )
    console.print(robots)
    # The checks' notes are paragraphs: they are in summary.json and report.html, and a
    # failed or unevaluated check's reason is in the verdict lines under the tables.
    checks = Table(title="checks (value and limit in the check's unit: docs/verdicts.md)")
    for col in ("check", "robot", "result", "value", "limit", "coverage (of the run)"):
        checks.add_column(col)
    for c in summary.checks:
        checks.add_row(
            c.name,
            c.robot,
            _RESULT[c.status],
            fmt_value(c.value),
            fmt_value(c.limit),
            f"{c.coverage:.0%}",
        )
    console.print(checks)
    string = summary.string
    if string is not None:
        chain = Table(title="string growth and gain")
        for col in (
            "robot",
            "follows",
            "peak (m)",
            "peak ratio",
            "steady (m)",
            "steady ratio",
            "slot (m)",
            "gain: certified",
            "gain: from the run",
        ):
            chain.add_column(col)
        for link in string.links:
            chain.add_row(
                link.robot,
                link.follows,
                fmt_value(link.peak_error),
                fmt_value(link.peak_ratio),
                fmt_value(link.steady_error),
                fmt_value(link.steady_ratio),
                fmt_value(string.slot_distance[link.robot].steady),
                fmt_value(link.certified_gain),
                fmt_value(link.measured_gain),
            )
        console.print(chain)
    links = summary.faults.links
    if links:
        actions = sorted({a for c in links.values() for a in c} - {"sent", "delivered"})
        faults = Table(title="faults (messages per link)")
        for col in ("link", "sent", "delivered", *actions):
            faults.add_column(col)
        for name, c in links.items():
            faults.add_row(name, *(str(c.get(a, 0)) for a in ("sent", "delivered", *actions)))
        console.print(faults)


@dataclass(frozen=True)
class RunOutputs:
    """What one run produced and where it wrote it.

    Attributes
    ----------
    scenario : Scenario
        The scenario as run (overrides applied).
    summary : dict
        The contents of ``summary.json``.
    trajectory : Trajectory
        The contents of ``trajectory.npz``.
    out_dir : Path
        The run's output directory.
    files : list of Path
        ``summary.json``, ``trajectory.npz`` and the figures (a distributed run's world,
        recorder and launcher also leave ``session.mcap``, ``world.json``,
        ``recorder.json`` and ``logs/`` in ``out_dir``).
    """

    scenario: Scenario
    summary: Summary
    trajectory: Trajectory
    out_dir: Path
    files: list[Path]


def execute(
    source: Path | Scenario,
    *,
    out_dir: Path | None,
    seed: int | None,
    noise_free: bool,
    plots: bool,
    launch: LaunchOptions | None = None,
    policy: str = DEFAULT_POLICY,
    hold_s: float = DEFAULT_HOLD_S,
    progress: bool = False,
) -> RunOutputs:
    """Run the scenario at ``source`` (a file, or for an in-process run a loaded one) and
    write its outputs.

    With ``launch`` the run is distributed (:func:`platoon.tools.launch.launcher.launch`;
    its processes read the file), else in-process with the loss ``policy`` and ``hold_s``
    (the launcher's are in ``launch``). ``progress`` shows a progress bar on a terminal:
    ticks, sim time and ETA, and for a distributed run the world's ticks/s, deadline
    misses and faults so far (from its ``progress`` lines, twice a wall second).
    """
    from platoon.agents.controller import check_controllers

    scenario = source if isinstance(source, Scenario) else load_scenario(source)
    if seed is not None or noise_free:
        scenario = scenario.with_overrides(seed=seed, noise_free=noise_free)
    # A bad controller reference fails before anything starts (a foreign agent's robot
    # is that program's business).
    foreign = frozenset(r for r, _ in (launch.agent_commands if launch is not None else ()))
    check_controllers(scenario, skip=foreign)
    out = out_dir if out_dir is not None else Path("out") / scenario.name
    if launch is not None:
        if isinstance(source, Scenario):
            raise TypeError("a distributed run starts from a scenario file")
        out.mkdir(parents=True, exist_ok=True)
        with _distributed_progress(progress, scenario) as on_progress:
            opts = replace(launch, out_dir=out, progress=on_progress)
            summary = launch_run(source, load_scenario(source), opts)
        traj = Trajectory.load(out / "trajectory.npz")
        files = write_outputs(scenario, traj, summary, out, plots=plots)
        return RunOutputs(scenario, summary, traj, out, files)
    from platoon.tools.inprocess import run_in_process

    if progress and sys.stderr.isatty():
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} ticks"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=True,
        ) as bar:
            task = bar.add_task(scenario.name, total=scenario.ticks)
            result = run_in_process(
                scenario,
                progress=lambda done, _total: bar.update(task, completed=done),
                policy=policy,
                hold_s=hold_s,
            )
    else:
        result = run_in_process(scenario, policy=policy, hold_s=hold_s)
    summary = summarise_in_process(result)
    files = write_outputs(result.scenario, result.trajectory, summary, out, plots=plots)
    return RunOutputs(result.scenario, summary, result.trajectory, out, files)


@contextlib.contextmanager
def _distributed_progress(
    enabled: bool, scenario: Scenario
) -> Iterator[Callable[[WorldProgress], None] | None]:
    """A progress bar fed by the world's progress lines, on a terminal only."""
    if not (enabled and sys.stderr.isatty()):
        yield None
        return
    dt = scenario.sim.dt
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} ticks"),
        TextColumn("sim {task.fields[sim]:.1f} s"),
        TextColumn("{task.fields[rate]:.0f} ticks/s"),
        TimeRemainingColumn(),
        TextColumn("misses {task.fields[misses]}  faults {task.fields[faults]}"),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task(
            scenario.name, total=scenario.ticks, sim=0.0, rate=0.0, misses=0, faults=0
        )
        last: list[tuple[float, int]] = []

        def update(p: WorldProgress) -> None:
            now = time.monotonic()
            rate = (p.k - last[0][1]) / (now - last[0][0]) if last and now > last[0][0] else 0.0
            last[:] = [(now, p.k)]
            bar.update(
                task, completed=p.k, sim=p.k * dt, rate=rate, misses=p.misses, faults=p.faults
            )

        yield update


#: Checks whose failure is said in their note: a value against a limit says little of it.
_SAID_IN_WORDS = frozenset({"certificate", "conformance", "sensors", "plant", "requirement"})


def verdict_lines(summary: Summary) -> list[str]:
    """The verdict line of a summary and, under it, what it rests on (docs/verdicts.md)."""
    checks = [c for c in summary.checks if c.status != NOT_APPLICABLE]
    evaluated = [c for c in checks if c.status != NOT_EVALUATED]
    held = sum(1 for c in evaluated if c.status == PASSED)
    head = f"{summary.verdict}: {len(evaluated)} of {len(checks)} checks evaluated, {held} held"
    lines = [head]
    by_name = {f"{c.name}:{c.robot}": c for c in checks}
    for name in summary.failed_checks:
        c = by_name[name]
        if c.limit is None or c.at is None or c.name in _SAID_IN_WORDS:
            lines.append(f"  failed: {name}: {c.note}")
        else:
            lines.append(
                f"  failed: {name}: first at t = {c.at:.2f} s; worst {fmt_value(c.value)} "
                f"against the limit {fmt_value(c.limit)}"
            )
    lines += [f"  not verified: {why}" for why in summary.not_verified]
    return lines


def report(summary: Summary, out: Path | None, quiet: bool) -> str:
    """Print a run's results (unless ``quiet``) and its verdict; return the verdict."""
    out_console = wide_console()
    if not quiet:
        print_summary(summary, out_console)
    # A run in which a robot never applied a command of its own has nothing to check
    # for it: say so, whatever the verdict.
    idle = [
        rid for rid, r in summary.robots.items() if r.held_ticks + r.braked_ticks >= summary.ticks
    ]
    if idle:
        out_console.print(
            f"WARNING: {', '.join(idle)} never applied a command of its own (every tick was "
            "held or braked by the loss policy); see the deadline misses and logs/",
            highlight=False,
        )
    lines = verdict_lines(summary)
    where = f"; wrote {out}/summary.json" if out is not None else ""
    if summary.mode == "log":
        lines[0] += f"; {summary.ticks} ticks from {summary.extra.get('log')}"
    else:
        lines[0] += f"; {summary.ticks} ticks in {summary.wall_time:.2f} s{where}"
    for line in lines:
        out_console.print(line, highlight=False, markup=False, soft_wrap=True)
    return summary.verdict
