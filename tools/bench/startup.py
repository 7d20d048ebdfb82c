"""What the agent template costs and saves: start-up and memory, forked against exec'd.

Each repetition runs the same short, unrecorded lockstep chain of N robots twice, once
with ``--agent-start fork`` (the agents forked from the template) and once with
``--agent-start exec`` (each agent importing its own stack), in alternating order, and
reports for each:

- start-up to tick 0 (``summary.json`` ``startup_to_tick0_s``) and, from the summary's
  per-agent breakdown, the medians of its phases: the fork request's answer (``fork_s``),
  opening the session (``session_s``), fetching the scenario (``fetch_s``) and building
  the controller with its LMI solve (``design_s``), and the template's own start
  (``template_ready_s``);
- the agents' memory: the proportional set size (PSS: a page shared by n processes
  counts 1/n to each) summed over the agents and the template, and their summed resident
  sets (RSS), read from ``/proc`` (``smaps``) :data:`MEMORY_SAMPLES` times, once the world
  runs (reading every agent's ``smaps`` costs CPU: it must not slow the start-up it
  measures); the figure is the largest sum.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import time
from pathlib import Path
from typing import Any

import psutil

from platoon.tools.bench import BenchError
from platoon.tools.bench.chain import platoon_argv
from platoon.tools.launch import AGENT_STARTS
from platoon.tools.launch.template import TEMPLATE_TITLE

__all__ = ["MODES", "startup_run"]

#: The two ways ``platoon run`` starts its agents (``--agent-start``), in bench order.
MODES = AGENT_STARTS

#: Wall seconds between two looks at the run (its world's log, then its memory).
SAMPLE_S = 0.1
#: Memory samples taken once the world runs.
MEMORY_SAMPLES = 3

#: Wall seconds one run may take before the bench gives up on it.
RUN_TIMEOUT_S = 600.0

#: What the titles of the processes to count start with (the template and the agents).
_TITLES = ("platoon agent",)


def _is_agent(title: str) -> bool:
    # An exec'd agent's command line is the `platoon` script's path, then `agent`.
    return title.startswith(_TITLES) or " agent --robot " in f" {title} "


def _running(world_log: Path) -> bool:
    """The world has started tick 0 (its status line, as the launcher logs it)."""
    try:
        return ": running" in world_log.read_text()
    except OSError:
        return False


def _memory(root: psutil.Process, n: int) -> tuple[int, int, int] | None:
    """``(summed PSS, summed RSS, agents)`` of ``root``'s agent processes, or None if
    fewer than ``n`` agents are up."""
    pss = rss = agents = 0
    try:
        family = root.children(recursive=True)
    except psutil.Error:
        return None
    for proc in family:
        try:
            title = " ".join(proc.cmdline()).strip()
            if not _is_agent(title):
                continue
            mem = proc.memory_full_info()
        except psutil.Error:
            continue
        pss += mem.pss
        rss += mem.rss
        agents += title != TEMPLATE_TITLE
    return (pss, rss, agents) if agents >= n else None


def startup_run(path: Path, out: Path, n: int, mode: str) -> dict[str, Any]:
    """One run of the ``n``-robot scenario at ``path`` with ``--agent-start mode``."""
    argv = platoon_argv("run", str(path), "--out", str(out), "--no-plots", "-q")
    argv += ["--no-record", "--allow-failed-checks", "--agent-start", mode]
    out.mkdir(parents=True, exist_ok=True)
    # Its stderr to a file: a pipe read only at the end could fill and stall the run.
    err_path = out / "platoon-run.stderr"
    with err_path.open("w") as err_file:
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err_file)
    root = psutil.Process(proc.pid)
    best: tuple[int, int, int] | None = None
    samples = 0
    world_log = out / "logs" / "world.log"
    deadline = time.monotonic() + RUN_TIMEOUT_S
    try:
        while proc.poll() is None:
            if time.monotonic() > deadline:
                raise BenchError(f"startup: a {mode} run of {n} robots took over {RUN_TIMEOUT_S} s")
            if samples < MEMORY_SAMPLES and _running(world_log):
                sample = _memory(root, n)
                samples += sample is not None
                if sample is not None and (best is None or sample[0] > best[0]):
                    best = sample
            try:
                proc.wait(timeout=SAMPLE_S)
            except subprocess.TimeoutExpired:
                pass
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    if proc.returncode != 0:
        lines = err_path.read_text().strip().splitlines() or [f"status {proc.returncode}"]
        raise BenchError(f"startup: platoon run --agent-start {mode} failed: {lines[-1]}")
    summary = json.loads((out / "summary.json").read_text())
    agents = summary["agents"].values()
    phases = {
        key: statistics.median(a[key] for a in agents) if all(key in a for a in agents) else None
        for key in ("fork_s", "session_s", "fetch_s", "design_s", "ready_s")
    }
    return {
        "startup_s": summary["startup_to_tick0_s"],
        "template_ready_s": summary["template_ready_s"],
        "agent_start": summary["agent_start"],
        **{f"median_{k}": v for k, v in phases.items()},
        "pss_bytes": None if best is None else best[0],
        "rss_bytes": None if best is None else best[1],
    }
