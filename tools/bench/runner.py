"""``platoon bench``: how fast the stack runs, against the bus's own limit, on this machine.

Every figure is measured in the same invocation, side by side, as the median of several
repetitions with their spread (min–max):

- **echo floors**: lockstep ticks/s of the echo platoons (:mod:`platoon.tools.bench.echo`),
  N agent processes with no physics, control, channel model or recording: the *lean*
  floor (raw msgpack, FIFO channels read with ``recv()``), which every ratio is taken
  against, and the echo with our inbox and validating encodings, kept as a second column;
- **lockstep**: ticks/s of a real ``platoon run`` of a chain of N robots (a leader and
  N-1 followers), recording on, and again with ``--no-record``; the world's per-tick round
  trip (``world.json`` ``lockstep``), and start-up to tick 0 (the summary's);
- **LMI solve**: each design method, cold and warm, in a fresh process
  (:mod:`platoon.tools.bench.lmi`);
- **realtime** at 100 Hz: deadline misses and tick jitter (``world.json`` ``realtime``);
- **in-process reference** ticks/s (:func:`platoon.tools.inprocess.run_in_process`);
- **recorder**: the rate a recorder sustains from a synthetic publisher, and its gaps;
- **live view**: recorded lockstep ticks/s without a view, with ``--view``, and with a
  Foxglove client subscribed to every channel (:mod:`platoon.tools.bench.view`);
- **hosts**: 32 robots at 50 Hz across hosts, the world in one network namespace and the
  agents in four, on rate-limited links (:mod:`platoon.tools.bench.hosts`): realtime for
  ``Plan.hosts_s`` (deadline misses, jitter, bus counters, start-up to tick 0), and
  lockstep for ``Plan.hosts_lockstep_s`` (ticks/s, and whether the trajectory is
  bit-identical to the in-process reference). Skipped, with the reason, where namespaces
  cannot be made (not root, no ``ip``).

The harness asserts nothing about time: these machines are shared and noisy. Targets are
compared in ``docs/performance.md``, by reading a run's output.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

from platoon.tools.bench import BenchError
from platoon.tools.bench.chain import chain_scenario, platoon_argv
from platoon.tools.bench.hosts import ROBOTS as HOSTS_ROBOTS
from platoon.tools.launch.children import python_module_argv

__all__ = ["FIGURES", "FULL", "QUICK", "BenchError", "Plan", "render", "run_bench"]


@dataclass(frozen=True)
class Plan:
    """What to measure, and how much."""

    ns: tuple[int, ...]
    ticks: int
    reps: int
    realtime_s: float
    realtime_ns: tuple[int, ...]
    inprocess_ns: tuple[int, ...]
    inprocess_ticks: int
    lmi_reps: int
    recorder_messages: int
    hosts_s: float
    hosts_lockstep_s: float
    #: Robots of the hosts figure, spread over its agent hosts.
    hosts_robots: int
    view_ns: tuple[int, ...] = ()
    startup_ns: tuple[int, ...] = ()


FULL = Plan(
    ns=(1, 3, 10, 32),
    ticks=2000,
    reps=3,
    realtime_s=60.0,
    realtime_ns=(3, 10),
    inprocess_ns=(3, 10, 32),
    inprocess_ticks=6000,
    lmi_reps=5,
    recorder_messages=60000,
    view_ns=(3, 10),
    startup_ns=(3, 10, 32),
    hosts_s=60.0,
    hosts_lockstep_s=20.0,
    hosts_robots=HOSTS_ROBOTS,
)
QUICK = Plan(
    ns=(1, 3),
    ticks=300,
    reps=1,
    realtime_s=2.0,
    realtime_ns=(3,),
    inprocess_ns=(3,),
    inprocess_ticks=1000,
    lmi_reps=1,
    recorder_messages=3000,
    view_ns=(3,),
    startup_ns=(3,),
    hosts_s=3.0,
    hosts_lockstep_s=2.0,
    # Two per agent host: every code path of the figure, at a quarter of its start-up
    # (tests/test_hosts32.py runs the 32 robots).
    hosts_robots=8,
)


def _stat(samples: Sequence[float]) -> dict[str, Any]:
    return {
        "median": statistics.median(samples),
        "min": min(samples),
        "max": max(samples),
        "samples": list(samples),
    }


def machine() -> dict[str, Any]:
    """The machine and the versions the figures were measured with."""
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cores": os.cpu_count(),
        "cpu": model,
        "python": platform.python_version(),
        "zenoh": version("eclipse-zenoh"),
        "numpy": version("numpy"),
        "platform": platform.platform(),
    }


def _run(path: Path, out: Path, *extra: str) -> tuple[dict[str, Any], dict[str, Any]]:
    argv = platoon_argv("run", str(path), "--out", str(out), "--no-plots", "-q")
    argv += ["--allow-failed-checks", *extra]
    done = subprocess.run(argv, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines()
        raise BenchError(f"platoon run {path.name} {' '.join(extra)}: {lines[-1] if lines else ''}")
    world = json.loads((out / "world.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    return world, summary


def _echo(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    from platoon.tools.bench.echo import echo_floor

    out = {}
    for n in plan.ns:
        runs: dict[bool, list[Any]] = {True: [], False: []}
        for _ in range(plan.reps):
            for lean in (True, False):  # interleaved: a drift of the load hits both
                note(f"echo floor, N = {n}, {'lean' if lean else 'our encoding'}")
                runs[lean].append(echo_floor(n, plan.ticks, lean=lean))
        out[str(n)] = {
            "lean_ticks_per_s": _stat([r.ticks_per_s for r in runs[True]]),
            "lean_round_trip_p50_us": _stat(
                [float(statistics.median(r.tick_ns)) / 1e3 for r in runs[True]]
            ),
            "ticks_per_s": _stat([r.ticks_per_s for r in runs[False]]),
            "round_trip_p50_us": _stat(
                [float(statistics.median(r.tick_ns)) / 1e3 for r in runs[False]]
            ),
        }
    return out


def _lockstep(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    duration = plan.ticks * 0.01
    for n in plan.ns:
        path = chain_scenario(tmp / f"chain-{n}.toml", n, duration)
        rows: dict[str, list[float]] = {}
        for rep in range(plan.reps):
            for record in (True, False):
                note(f"lockstep, N = {n}, {'recording' if record else 'no recording'}")
                flags = () if record else ("--no-record",)
                world, summary = _run(path, tmp / f"run-{n}-{rep}-{record}", *flags)
                tag = "rec" if record else "norec"
                rows.setdefault(f"ticks_per_s_{tag}", []).append(plan.ticks / world["wall_time"])
                rows.setdefault(f"round_trip_p50_us_{tag}", []).append(
                    world["lockstep"]["round_trip_p50_us"]
                )
                rows.setdefault(f"round_trip_p99_us_{tag}", []).append(
                    world["lockstep"]["round_trip_p99_us"]
                )
                rows.setdefault(f"startup_s_{tag}", []).append(summary["startup_to_tick0_s"])
                if record:
                    rows.setdefault("recorded_gaps", []).append(
                        summary["bus"]["recorded"]["total_gaps"]
                    )
        out[str(n)] = {name: _stat(v) for name, v in rows.items()}
    return out


def _lmi(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    from platoon.tools.bench.lmi import METHODS

    out = {}
    for method in METHODS:
        note(f"LMI solve, {method}")
        samples = []
        for _ in range(plan.reps):
            argv = python_module_argv("platoon.tools.bench.lmi", method, str(plan.lmi_reps))
            done = subprocess.run(argv, capture_output=True, text=True, check=False)
            if done.returncode != 0:
                raise BenchError(f"LMI solve {method}: {done.stderr.strip()[-300:]}")
            samples.append(json.loads(done.stdout))
        out[method] = {
            "import_s": _stat([s["import_s"] for s in samples]),
            "cold_s": _stat([s["cold_s"] for s in samples]),
            "warm_s": _stat([w for s in samples for w in s["warm_s"]]),
        }
    return out


def _realtime(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    out = {}
    for n in plan.realtime_ns:
        path = chain_scenario(tmp / f"rt-{n}.toml", n, plan.realtime_s)
        misses, p99, worst = [], [], []
        for rep in range(plan.reps):
            note(f"realtime 100 Hz, N = {n}, {plan.realtime_s:g} s")
            world, _ = _run(path, tmp / f"rt-{n}-{rep}", "--clock", "realtime", "--no-record")
            misses.append(float(sum(world["bus"]["deadline_misses"].values())))
            p99.append(world["realtime"]["jitter_p99_s"] * 1e3)
            worst.append(world["realtime"]["jitter_max_s"] * 1e3)
        out[str(n)] = {
            "deadline_misses": _stat(misses),
            "jitter_p99_ms": _stat(p99),
            "jitter_max_ms": _stat(worst),
        }
    return out


def _inprocess(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    from platoon.protocol.scenario import load_scenario
    from platoon.tools.inprocess import run_in_process

    out = {}
    for n in plan.inprocess_ns:
        scen = load_scenario(chain_scenario(tmp / f"ip-{n}.toml", n, plan.inprocess_ticks * 0.01))
        note(f"in-process reference, N = {n}")
        rates = [scen.ticks / run_in_process(scen).wall_time for _ in range(plan.reps)]
        out[str(n)] = {"ticks_per_s": _stat(rates)}
    return out


def _recorder(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    from platoon.tools.bench.recorder import sustained_rate

    note(f"recorder, {plan.recorder_messages} messages")
    runs = [sustained_rate(plan.recorder_messages, tmp / f"rec-{i}") for i in range(plan.reps)]
    return {
        "messages_per_s": _stat([r["messages_per_s"] for r in runs]),
        "gaps": _stat([float(r["gaps"]) for r in runs]),
        "lost": _stat([float(r["lost"]) for r in runs]),
    }


def _view(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    from platoon.tools.bench.view import VARIANTS, view_run

    out: dict[str, Any] = {}
    for n in plan.view_ns:
        path = chain_scenario(tmp / f"view-{n}.toml", n, plan.ticks * 0.01)
        rates: dict[str, list[float]] = {v: [] for v in VARIANTS}
        frames: list[float] = []
        for rep in range(plan.reps):
            for variant in VARIANTS:  # interleaved: a drift of the load hits all three
                note(f"live view, N = {n}, {variant}")
                world, got = view_run(path, tmp / f"view-{n}-{rep}-{variant}", variant)
                rates[variant].append(plan.ticks / world["wall_time"])
                if variant == "watched":
                    frames.append(float(got))
        row: dict[str, Any] = {f"ticks_per_s_{v}": _stat(r) for v, r in rates.items()}
        row["frames_watched"] = _stat(frames)
        out[str(n)] = row
    return out


#: Sim seconds of a start-up run: long enough to read the agents' memory once the world
#: runs (about a second of wall time or more), at least this much, and about
#: ``STARTUP_ROBOT_S / N`` for N robots.
STARTUP_MIN_S = 2.0
STARTUP_ROBOT_S = 60.0


def _startup(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    from platoon.tools.bench.startup import MODES, startup_run

    out: dict[str, Any] = {}
    for n in plan.startup_ns:
        path = chain_scenario(tmp / f"startup-{n}.toml", n, max(STARTUP_MIN_S, STARTUP_ROBOT_S / n))
        rows: dict[str, dict[str, list[float]]] = {m: {} for m in MODES}
        for rep in range(plan.reps):
            # Alternating which goes first: a drift of the load hits both.
            for mode in MODES if rep % 2 == 0 else MODES[::-1]:
                note(f"start-up, N = {n}, agents by {mode}")
                got = startup_run(path, tmp / f"startup-{n}-{rep}-{mode}", n, mode)
                for key, value in got.items():
                    if isinstance(value, (int, float)) and not isinstance(value, bool):
                        rows[mode].setdefault(key, []).append(float(value))
        out[str(n)] = {m: {k: _stat(v) for k, v in r.items()} for m, r in rows.items()}
    return out


def _hosts(plan: Plan, tmp: Path, note: Callable[[str], None]) -> dict[str, Any]:
    from platoon.protocol.scenario import load_scenario
    from platoon.tools.bench import hosts
    from platoon.tools.inprocess import run_in_process

    reason = hosts.unavailable_reason()
    if reason is not None:
        note(f"hosts: skipped: {reason}")
        return {"skipped": reason}
    out: dict[str, Any] = {
        "topology": {
            "robots": plan.hosts_robots,
            "agent_hosts": hosts.AGENT_HOSTS,
            "tick_s": hosts.TICK_S,
            "rate_mbit": hosts.RATE_MBIT,
            "burst_bytes": hosts.BURST_BYTES,
            "latency_ms": hosts.LATENCY_MS,
        }
    }
    rt_path = hosts.hosts_scenario(tmp / "hosts-rt.toml", plan.hosts_s, plan.hosts_robots)
    ls_path = hosts.hosts_scenario(tmp / "hosts-ls.toml", plan.hosts_lockstep_s, plan.hosts_robots)
    note(f"hosts: in-process reference, {plan.hosts_lockstep_s:g} s")
    ref = run_in_process(load_scenario(ls_path)).trajectory
    rows: dict[str, dict[str, list[float]]] = {"realtime": {}, "lockstep": {}}
    identical: list[bool] = []

    def counters(row: dict[str, list[float]], run: hosts.StarRun) -> None:
        bus = run.world["bus"]
        misses = bus["deadline_misses"].values()
        for name, value in (
            ("startup_s", run.startup_s),
            ("published", sum(bus["published"].values())),
            ("received", sum(bus["received"].values())),
            ("rejected", sum(bus["rejected"].values())),
            ("deadline_misses", sum(misses)),
            ("deadline_misses_max_robot", max(misses, default=0)),
            # The busiest link end's mean rate, and what the token buckets held back.
            (
                "link_mbit_s_max",
                max(c["bytes"] for c in run.links.values()) * 8e-6 / run.world["wall_time"],
            ),
            ("tbf_overlimits", sum(c["overlimits"] for c in run.links.values())),
            ("tbf_drops", sum(c["drops"] for c in run.links.values())),
        ):
            row.setdefault(name, []).append(float(value))

    with hosts.Star() as star:
        for rep in range(plan.reps):
            note(
                f"hosts: realtime {1 / hosts.TICK_S:g} Hz, {plan.hosts_robots} robots on "
                f"{hosts.AGENT_HOSTS} hosts, {plan.hosts_s:g} s"
            )
            run = hosts.run_star(star, rt_path, tmp / f"hosts-rt-{rep}", "realtime")
            row = rows["realtime"]
            counters(row, run)
            rt = run.world["realtime"]
            row.setdefault("ticks", []).append(float(rt["ticks"]))
            for q in ("p50", "p99", "max"):
                row.setdefault(f"jitter_{q}_ms", []).append(rt[f"jitter_{q}_s"] * 1e3)
            note(f"hosts: lockstep, {plan.hosts_lockstep_s:g} s")
            run = hosts.run_star(star, ls_path, tmp / f"hosts-ls-{rep}", "lockstep")
            row = rows["lockstep"]
            counters(row, run)
            ticks = run.world["lockstep"]["ticks"]
            row.setdefault("ticks", []).append(float(ticks))
            row.setdefault("ticks_per_s", []).append(ticks / run.world["wall_time"])
            identical.append(hosts.bit_identical(tmp / f"hosts-ls-{rep}" / "trajectory.npz", ref))
    out["realtime"] = {name: _stat(v) for name, v in rows["realtime"].items()}
    out["realtime"]["expected_ticks"] = load_scenario(rt_path).ticks
    out["lockstep"] = {name: _stat(v) for name, v in rows["lockstep"].items()}
    out["lockstep"]["expected_ticks"] = load_scenario(ls_path).ticks
    out["lockstep"]["bit_identical"] = identical
    return out


#: The figures, in the order they are measured; each takes (plan, scratch dir, note).
FIGURES: dict[str, Callable[[Plan, Path, Callable[[str], None]], dict[str, Any]]] = {
    "echo": _echo,
    "lockstep": _lockstep,
    "lmi": _lmi,
    "realtime": _realtime,
    "inprocess": _inprocess,
    "recorder": _recorder,
    "view": _view,
    "startup": _startup,
    "hosts": _hosts,
}


def run_bench(
    plan: Plan, only: Sequence[str] = (), note: Callable[[str], None] = lambda s: None
) -> dict[str, Any]:
    """Measure every figure of ``plan`` (or those in ``only``) and return the results."""
    chosen = [f for f in FIGURES if not only or f in only]
    result: dict[str, Any] = {"machine": machine(), "plan": asdict(plan), "figures": {}}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="platoon-bench-") as d:
        tmp = Path(d)
        for fig in chosen:
            result["figures"][fig] = FIGURES[fig](plan, tmp, note)
    result["wall_s"] = time.perf_counter() - t0
    result["derived"] = derived(result["figures"])
    return result


def derived(figs: dict[str, Any]) -> dict[str, Any]:
    """Ratios: lockstep to the echo floor, recording overhead, cost per robot-tick."""
    out: dict[str, Any] = {}
    echo, lock = figs.get("echo", {}), figs.get("lockstep", {})
    for n, row in lock.items():
        rec = row["ticks_per_s_rec"]["median"]
        norec = row["ticks_per_s_norec"]["median"]
        d = {
            "recording_overhead": 1.0 - rec / norec,
            "us_per_robot_tick": 1e6 / (rec * int(n)),
        }
        if n in echo:
            # Against the lean floor; and against the echo with our encoding, as before.
            d["ratio_to_floor"] = rec / echo[n]["lean_ticks_per_s"]["median"]
            d["ratio_to_our_echo"] = rec / echo[n]["ticks_per_s"]["median"]
        out[n] = d
    for n, row in figs.get("view", {}).items():
        off = row["ticks_per_s_off"]["median"]
        out.setdefault(f"view-{n}", {}).update(
            {
                "served_slowdown": 1.0 - row["ticks_per_s_served"]["median"] / off,
                "watched_slowdown": 1.0 - row["ticks_per_s_watched"]["median"] / off,
            }
        )
    return out


def _fmt(stat: dict[str, Any], scale: float = 1.0, digits: int = 0) -> str:
    med, lo, hi = (stat[k] * scale for k in ("median", "min", "max"))
    if lo == hi:
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({lo:.{digits}f}–{hi:.{digits}f})"


def render(result: dict[str, Any]) -> None:
    """Print the tables."""
    from rich.console import Console
    from rich.table import Table

    # Wide enough for the lockstep table even when piped (rich assumes 80 columns then).
    console = Console(width=max(Console().width, 120))
    m = result["machine"]
    console.print(
        f"[bold]platoon bench[/bold]: {m['cores']} cores, {m['cpu']}; Python {m['python']}, "
        f"zenoh {m['zenoh']}, numpy {m['numpy']}; {result['wall_s']:.0f} s. Medians "
        f"(min–max) of {result['plan']['reps']} repetition(s)."
    )
    figs, der = result["figures"], result["derived"]
    if "echo" in figs or "lockstep" in figs:
        t = Table(title="Lockstep (ticks/s), chain of N robots")
        for col in (
            "N",
            "lean floor",
            "our echo",
            "rec",
            "no rec",
            "ratio",
            "ratio (our echo)",
            "rec cost",
            "µs/robot·tick",
            "round trip p50/p99 µs",
            "start-up s",
        ):
            t.add_column(col, justify="right")
        ns = sorted({*figs.get("echo", {}), *figs.get("lockstep", {})}, key=int)
        for n in ns:
            e = figs.get("echo", {}).get(n)
            lk = figs.get("lockstep", {}).get(n)
            d = der.get(n, {})
            t.add_row(
                n,
                _fmt(e["lean_ticks_per_s"]) if e else "—",
                _fmt(e["ticks_per_s"]) if e else "—",
                _fmt(lk["ticks_per_s_rec"]) if lk else "—",
                _fmt(lk["ticks_per_s_norec"]) if lk else "—",
                f"{d['ratio_to_floor']:.2f}" if "ratio_to_floor" in d else "—",
                f"{d['ratio_to_our_echo']:.2f}" if "ratio_to_our_echo" in d else "—",
                f"{100 * d['recording_overhead']:.0f} %" if lk else "—",
                f"{d['us_per_robot_tick']:.0f}" if lk else "—",
                f"{lk['round_trip_p50_us_rec']['median']:.0f} / "
                f"{lk['round_trip_p99_us_rec']['median']:.0f}"
                if lk
                else "—",
                _fmt(lk["startup_s_rec"], digits=1) if lk else "—",
            )
        console.print(t)
    if "lmi" in figs:
        t = Table(title="LMI solve (s), fresh process per repetition")
        for col in ("method", "import", "cold", "warm"):
            t.add_column(col, justify="right")
        for method, row in figs["lmi"].items():
            t.add_row(
                method,
                _fmt(row["import_s"], digits=2),
                _fmt(row["cold_s"], digits=3),
                _fmt(row["warm_s"], digits=3),
            )
        console.print(t)
    if "realtime" in figs:
        t = Table(title=f"Realtime at 100 Hz for {result['plan']['realtime_s']:g} s")
        for col in ("N", "deadline misses", "jitter p99 ms", "jitter max ms"):
            t.add_column(col, justify="right")
        for n, row in figs["realtime"].items():
            t.add_row(
                n,
                _fmt(row["deadline_misses"]),
                _fmt(row["jitter_p99_ms"], digits=2),
                _fmt(row["jitter_max_ms"], digits=2),
            )
        console.print(t)
    if "inprocess" in figs:
        t = Table(title="In-process reference")
        t.add_column("N", justify="right")
        t.add_column("ticks/s", justify="right")
        for n, row in figs["inprocess"].items():
            t.add_row(n, _fmt(row["ticks_per_s"]))
        console.print(t)
    if figs.get("view"):
        t = Table(title="Live view: recorded lockstep ticks/s without, with, and watched")
        for col in ("N", "no view", "--view", "slowdown", "watched", "slowdown", "frames"):
            t.add_column(col, justify="right")
        for n, row in figs["view"].items():
            d = der[f"view-{n}"]
            t.add_row(
                n,
                _fmt(row["ticks_per_s_off"]),
                _fmt(row["ticks_per_s_served"]),
                f"{100 * d['served_slowdown']:.1f} %",
                _fmt(row["ticks_per_s_watched"]),
                f"{100 * d['watched_slowdown']:.1f} %",
                _fmt(row["frames_watched"]),
            )
        console.print(t)
    if "startup" in figs:
        _render_startup(console, figs["startup"])
    if "hosts" in figs:
        _render_hosts(console, result["plan"], figs["hosts"])
    if "recorder" in figs:
        r = figs["recorder"]
        console.print(
            f"Recorder: {_fmt(r['messages_per_s'])} messages/s sustained from one publisher; "
            f"gaps {_fmt(r['gaps'])}, lost {_fmt(r['lost'])}."
        )


def _render_hosts(console: Any, plan: dict[str, Any], h: dict[str, Any]) -> None:
    from rich.table import Table

    if "skipped" in h:
        console.print(f"Hosts: skipped: {h['skipped']}.")
        return
    topo = h["topology"]
    t = Table(
        title=f"{topo['robots']} robots at {1 / topo['tick_s']:g} Hz, the world's host and "
        f"{topo['agent_hosts']} agent hosts (network namespaces; tbf {topo['rate_mbit']} "
        f"Mbit/s, burst {topo['burst_bytes'] // 1024} KiB, latency {topo['latency_ms']} ms)"
    )
    rt, ls = h["realtime"], h["lockstep"]
    t.add_column("")
    t.add_column(f"realtime, {plan['hosts_s']:g} s", justify="right")
    t.add_column(f"lockstep, {plan['hosts_lockstep_s']:g} s", justify="right")

    def both(key: str, digits: int = 0) -> tuple[str, str]:
        return _fmt(rt[key], digits=digits), _fmt(ls[key], digits=digits)

    jitter = " / ".join(_fmt(rt[f"jitter_{q}_ms"], digits=2) for q in ("p50", "p99", "max"))
    rows = [
        ("ticks (expected)", *(f"{_fmt(r['ticks'])} ({r['expected_ticks']})" for r in (rt, ls))),
        ("ticks/s", "—", _fmt(ls["ticks_per_s"])),
        ("deadline misses, total", *both("deadline_misses")),
        ("deadline misses, max per robot", *both("deadline_misses_max_robot")),
        ("jitter p50 / p99 / max ms", jitter, "—"),
        ("messages published", *both("published")),
        ("messages received", *both("received")),
        ("messages rejected", *both("rejected")),
        ("start-up to tick 0 s", *both("startup_s", digits=1)),
        ("busiest link, mean Mbit/s", *both("link_mbit_s_max", digits=2)),
        ("tbf overlimits / drops", *(f"{_fmt(r['tbf_overlimits'])} / {_fmt(r['tbf_drops'])}"
                                     for r in (rt, ls))),
        ("bit-identical to in-process", "—", ", ".join(map(str, ls["bit_identical"]))),
    ]  # fmt: skip
    for row in rows:
        t.add_row(*row)
    console.print(t)


def _render_startup(console: Any, startup: dict[str, Any]) -> None:
    from rich.table import Table

    t = Table(
        title="Start-up to tick 0 (s) and the agents' memory (MiB): forked from the template, "
        "or each started from scratch (medians of the agents' phases)"
    )
    for col in (
        "N",
        "fork",
        "exec",
        "template ready",
        "fork answered",
        "session",
        "fetch",
        "design (fork / exec)",
        "PSS (fork / exec)",
        "RSS (fork / exec)",
    ):
        t.add_column(col, justify="right")
    mib = 1.0 / (1 << 20)

    def pair(f: dict[str, Any], e: dict[str, Any], key: str, scale: float = 1.0) -> str:
        if key not in f or key not in e:
            return "—"
        digits = 0 if scale != 1.0 else 2
        return f"{_fmt(f[key], scale, digits)} / {_fmt(e[key], scale, digits)}"

    for n, row in startup.items():
        f, e = row["fork"], row["exec"]

        t.add_row(
            n,
            _fmt(f["startup_s"], digits=2),
            _fmt(e["startup_s"], digits=2),
            _fmt(f["template_ready_s"], digits=2) if "template_ready_s" in f else "—",
            _fmt(f["median_fork_s"], digits=2) if "median_fork_s" in f else "—",
            _fmt(f["median_session_s"], digits=3),
            _fmt(f["median_fetch_s"], digits=3),
            pair(f, e, "median_design_s"),
            pair(f, e, "pss_bytes", mib),
            pair(f, e, "rss_bytes", mib),
        )
    console.print(t)
