"""``platoon sweep``: measure how a scenario degrades over a grid of fault strengths.

For each value of one fault parameter and each of several seeds, the scenario runs with
one extra ``[[fault]]`` table (the swept fault, over the whole run) appended to its text,
so every run goes through the same validation as a file. Runs are in-process by default:
the lockstep runtime is bit-identical to them (``tests/test_faults_distributed.py``), and
they are
faster by the cost of process start-up. ``--distributed`` runs each through
``platoon run`` instead (recording off).

Because each fault draws the same numbers whatever its strength (:mod:`platoon.world.channel`),
a larger drop probability drops a superset of the messages of a smaller one, seed by
seed: the curves are not blurred by independent draws between grid points.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import statistics
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import click
from rich.table import Table

from platoon.protocol.scenario import Scenario, load_scenario, parse_scenario
from platoon.tools.console import json_safe, wide_console
from platoon.tools.verdict.records import Summary

__all__ = [
    "DEFAULT_TOLERANCE",
    "SWEPT_PARAMETER",
    "SweepPoint",
    "parse_set",
    "parse_values",
    "print_sweep",
    "run_sweep",
    "summarise",
    "write_sweep",
]

#: The parameter a sweep varies by default, per fault kind.
SWEPT_PARAMETER = {
    "drop": "p",
    "burst": "p",
    "duplicate": "p",
    "reorder": "p",
    "corrupt": "p",
    "delay": "delay",
}
#: Default convergence tolerance on the steady-state formation error, m.
DEFAULT_TOLERANCE = 0.05


@dataclass(frozen=True)
class SweepPoint:
    """The metrics of one run of a sweep."""

    value: float
    seed: int
    steady_formation_error: float
    peak_formation_error: float
    steady_leader_error: float
    max_u: float
    saturations: int
    held_ticks: int
    braked_ticks: int
    passed: bool


def _toml_value(v: Any) -> str:
    return json.dumps(v)  # numbers, strings and booleans are the same in TOML and JSON


def fault_table(fields: dict[str, Any]) -> str:
    """A ``[[fault]]`` table as TOML text."""
    lines = ["", "[[fault]]"] + [f"{k} = {_toml_value(v)}" for k, v in fields.items()]
    return "\n".join(lines) + "\n"


def swept_scenario(base: Scenario, fault: dict[str, Any], seed: int) -> Scenario:
    """``base`` with ``fault`` appended as a ``[[fault]]`` table and the seed replaced."""
    text = base.text + fault_table(fault)
    scn = parse_scenario(text, f"{base.source} (+ swept fault)")
    return scn.with_overrides(seed=seed) if seed != scn.sim.seed else scn


def _metrics(value: float, seed: int, summary: Summary, tol: float) -> SweepPoint:
    robots = summary.robots
    followers = [r for r in robots.values() if r.role == "follower"] or list(robots.values())
    leader = next((r for r in robots.values() if r.role == "leader"), None)
    steady = max(_nan(r.steady_state_position_error) for r in followers)
    return SweepPoint(
        value=value,
        seed=seed,
        steady_formation_error=steady,
        peak_formation_error=max(_nan(r.peak_position_error) for r in followers),
        steady_leader_error=math.nan
        if leader is None
        else _nan(leader.steady_state_position_error),
        max_u=max(_nan(r.max_u_norm) for r in robots.values()),
        saturations=sum(r.saturations.total for r in robots.values()),
        held_ticks=sum(r.held_ticks for r in robots.values()),
        braked_ticks=sum(r.braked_ticks for r in robots.values()),
        passed=bool(math.isfinite(steady) and steady <= tol),
    )


def _nan(x: float | None) -> float:
    """A metric the run could not compute (None) as NaN, which fails a sweep's tolerance."""
    return math.nan if x is None else x


# -- in-process runs, optionally in worker processes -----------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(path: str) -> None:
    from platoon.agents.build import build_controller
    from platoon.agents.controller import make_controller

    base = load_scenario(path)
    _WORKER["base"] = base
    # A stateless controller (the paper's law) is designed once and serves every run; any
    # other is made afresh for each run, as a distributed run's agent is.
    _WORKER["controllers"] = {
        r.id: build_controller(base, r.id)
        for r in base.robots
        if type(make_controller(base, r.id)).stateless
    }


def _run_one(fault: dict[str, Any], value: float, seed: int, tol: float) -> SweepPoint:
    from platoon.agents.build import build_controller
    from platoon.tools.inprocess import run_in_process
    from platoon.tools.runner import summarise_in_process

    scn = swept_scenario(_WORKER["base"], fault, seed)
    kept = _WORKER["controllers"]
    controllers = {r.id: kept.get(r.id) or build_controller(scn, r.id) for r in scn.robots}
    result = run_in_process(scn, controllers=controllers)
    return _metrics(value, seed, summarise_in_process(result), tol)


@contextlib.contextmanager
def sweep_progress(total: int, *, enabled: bool) -> Iterator[Callable[[SweepPoint], None] | None]:
    """A progress bar over a sweep's runs (on a terminal only): runs done, ETA, the last
    run's value and seed, and how many converged so far."""
    if not (enabled and sys.stderr.isatty()):
        yield None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("[bold]sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("last {task.fields[last]}  converged {task.fields[ok]}"),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task("sweep", total=total, last="—", ok=0)
        ok = 0

        def tick(point: SweepPoint) -> None:
            nonlocal ok
            ok += point.passed
            bar.update(task, advance=1, last=f"{point.value:g} seed {point.seed}", ok=ok)

        yield tick


def run_sweep(
    path: Path,
    fault: dict[str, Any],
    param: str,
    values: Iterable[float],
    seeds: Iterable[int],
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    jobs: int = 1,
    distributed_out: Path | None = None,
    on_point: Callable[[SweepPoint], None] | None = None,
) -> list[SweepPoint]:
    """Run the grid ``values × seeds`` and return one :class:`SweepPoint` per run.

    ``on_point`` is called with each point as its run ends (in completion order; the
    returned list is in grid order), for a progress display.

    Raises
    ------
    ScenarioError
        The scenario, or the swept fault at some value, is invalid (one line).
    """
    base = load_scenario(path)
    values, seeds = list(values), list(seeds)
    grid = [(v, s) for v in values for s in seeds]
    for v in values:
        swept_scenario(base, {**fault, param: v}, seeds[0])  # fail fast, before any run
    done = on_point or (lambda point: None)

    def each(point: SweepPoint) -> SweepPoint:
        done(point)
        return point

    if distributed_out is not None:
        return [
            each(
                _run_distributed(path, base, {**fault, param: v}, v, s, tolerance, distributed_out)
            )
            for v, s in grid
        ]
    # Design in this process first: an infeasible LMI fails here, in one line, rather
    # than inside a worker.
    _init_worker(str(path))
    if jobs <= 1:
        return [each(_run_one({**fault, param: v}, v, s, tolerance)) for v, s in grid]
    with ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=get_context("spawn"),  # never fork: a worker starts clean
        initializer=_init_worker,
        initargs=(str(path),),
    ) as pool:
        futures = [pool.submit(_run_one, {**fault, param: v}, v, s, tolerance) for v, s in grid]
        for future in as_completed(futures):
            done(future.result())
        return [f.result() for f in futures]


def _run_distributed(
    path: Path,
    base: Scenario,
    fault: dict[str, Any],
    value: float,
    seed: int,
    tol: float,
    out: Path,
) -> SweepPoint:
    from platoon.tools.launch.launcher import LaunchOptions, launch

    run_dir = out / "runs" / f"{value:g}-seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    scen_path = run_dir / "scenario.toml"
    scen_path.write_text(base.text + fault_table(fault))
    summary = launch(
        scen_path, load_scenario(scen_path), LaunchOptions(out_dir=run_dir, seed=seed, record=False)
    )
    return _metrics(value, seed, summary, tol)


def summarise(points: list[SweepPoint]) -> list[dict[str, Any]]:
    """Per value: median, min and max over seeds of each metric, and the pass count."""
    rows = []
    for v in sorted({p.value for p in points}):
        ps = [p for p in points if p.value == v]
        row: dict[str, Any] = {"value": v, "seeds": len(ps), "converged": sum(p.passed for p in ps)}
        for name in (
            "steady_formation_error",
            "peak_formation_error",
            "steady_leader_error",
            "max_u",
            "saturations",
            "held_ticks",
            "braked_ticks",
        ):
            xs = [getattr(p, name) for p in ps]
            row[name] = {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}
        rows.append(row)
    return rows


def plot_sweep(
    rows: list[dict[str, Any]],
    points: list[SweepPoint],
    path: Path,
    *,
    title: str,
    xlabel: str,
    tolerance: float,
) -> None:
    """Steady-state and peak formation error against the fault strength, seeds spread."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), dpi=110, layout="constrained")
    axes = fig.subplots(1, 2)
    xs = [r["value"] for r in rows]
    for ax, name, label in (
        (axes[0], "steady_formation_error", "steady-state formation error (m)"),
        (axes[1], "peak_formation_error", "peak formation error (m)"),
    ):
        med = [r[name]["median"] for r in rows]
        lo = [r[name]["min"] for r in rows]
        hi = [r[name]["max"] for r in rows]
        ax.fill_between(xs, lo, hi, alpha=0.25, label="min–max over seeds")
        ax.plot(xs, med, marker="o", label="median")
        ax.scatter(
            [p.value for p in points],
            [getattr(p, name) for p in points],
            s=8,
            c="k",
            alpha=0.5,
            label="runs",
        )
        if name == "steady_formation_error":
            ax.axhline(tolerance, color="C3", ls="--", lw=1, label=f"{tolerance:g} m")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path)


def parse_values(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"must be numbers separated by commas, got {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise click.BadParameter(f"must be finite numbers separated by commas, got {text!r}")
    return values


def parse_set(items: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise click.BadParameter(f"must be KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def write_sweep(
    base: Scenario,
    fault: dict[str, Any],
    param: str,
    values: list[float],
    seed_list: list[int],
    points: list[SweepPoint],
    out: Path,
    *,
    tolerance: float,
    distributed: bool,
    plots: bool,
) -> dict[str, Any]:
    """Write ``sweep.json``, ``sweep.csv`` and (with ``plots``) ``sweep.png`` to ``out``.

    Returns what ``sweep.json`` holds (the per-value ``rows`` of :func:`summarise` among it).
    """
    out.mkdir(parents=True, exist_ok=True)
    rows = summarise(points)
    result = {
        "scenario": base.source,
        "fault": fault,
        "param": param,
        "values": values,
        "seeds": seed_list,
        "tolerance": tolerance,
        "mode": "distributed" if distributed else "in-process",
        "rows": rows,
        "runs": [p.__dict__ for p in points],
    }
    (out / "sweep.json").write_text(json.dumps(json_safe(result), indent=2, allow_nan=False) + "\n")
    with (out / "sweep.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(SweepPoint.__dataclass_fields__))
        writer.writeheader()
        for p in points:
            writer.writerow(p.__dict__)
    if plots:
        kind, link, robot = fault["kind"], fault["link"], fault["robot"]
        plot_sweep(
            rows,
            points,
            out / "sweep.png",
            title=f"{base.name}: {kind} on {link}/{robot}",
            xlabel=f"{kind} {param}",
            tolerance=tolerance,
        )
    return result


def print_sweep(
    base: Scenario,
    fault: dict[str, Any],
    param: str,
    rows: list[dict[str, Any]],
    out: Path,
    *,
    seeds: int,
    tolerance: float,
    plots: bool,
    quiet: bool = False,
) -> None:
    """Print the sweep's table (unless ``quiet``) and where its files went."""
    kind, link, robot = fault["kind"], fault["link"], fault["robot"]
    table = Table(title=f"{base.name}: {kind} {param} on {link}/{robot}, {seeds} seeds")
    for col in (
        param,
        "steady |e_p| (m)",
        "peak |e_p| (m)",
        "max |u|",
        "saturations",
        "held",
        "braked",
        f"<= {tolerance:g} m",
    ):
        table.add_column(col)

    def spread(m: dict[str, float]) -> str:
        return f"{m['median']:.4g} [{m['min']:.3g}–{m['max']:.3g}]"

    for r in rows:
        table.add_row(
            f"{r['value']:g}",
            spread(r["steady_formation_error"]),
            spread(r["peak_formation_error"]),
            f"{r['max_u']['max']:.3g}",
            f"{r['saturations']['median']:g}",
            f"{r['held_ticks']['median']:g}",
            f"{r['braked_ticks']['median']:g}",
            f"{r['converged']}/{r['seeds']}",
        )
    console = wide_console()
    if not quiet:
        console.print(table)
    console.print(
        f"wrote {out}/sweep.json, sweep.csv" + ("" if not plots else ", sweep.png"), highlight=False
    )
