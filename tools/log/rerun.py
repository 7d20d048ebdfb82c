"""``platoon rerun``: run a log's scenario and seed again, and compare the two logs.

The same code on the same scenario and seed must give the same log in lockstep: the
rerun uses the recorded run id, so every ``meas``, ``cmd`` and ``state`` payload must be
byte-identical. Gains are compared without their wall-time fields (solve and start-up
times); events by tick, kind and robot; liveliness records are not compared (their
timing is wall-clock).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from platoon.protocol.errors import PlatoonError
from platoon.protocol.scenario import load_scenario
from platoon.tools.launch.launcher import LaunchOptions, launch
from platoon.tools.log.reader import LogFile, open_log
from platoon.tools.log.session import load_run

__all__ = ["RerunResult", "compare_logs", "rerun"]

#: Keys whose payloads must be byte-identical between two lockstep runs.
_EXACT = ("meas", "cmd", "state")
#: Certificate fields that measure wall time.
_TIMING = {"solve_time_s"}


class RerunError(PlatoonError, ValueError):
    """Raised for logs that cannot be rerun (a realtime run, no run metadata)."""


@dataclass
class RerunResult:
    """Outcome of a comparison of two logs."""

    compared: dict[str, int] = field(default_factory=dict)
    differences: list[str] = field(default_factory=list)
    new_log: Path | None = None

    @property
    def identical(self) -> bool:
        """True when nothing differed."""
        return not self.differences and bool(self.compared)


def _by_key(log: LogFile, root: str) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    for m in log.messages:
        rel = m.topic.removeprefix(root)
        out[rel].append(m.data)
    return out


def _strip(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in _TIMING}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def compare_logs(old: LogFile, new: LogFile) -> RerunResult:
    """Compare two logs of the same run id message by message."""
    a, b = load_run(old), load_run(new)
    result = RerunResult()
    if a.run != b.run:
        result.differences.append(f"run ids differ: {a.run} vs {b.run}")
        return result
    root = a.keys.root + "/"
    old_keys, new_keys = _by_key(old, root), _by_key(new, root)
    for rel in sorted(set(old_keys) | set(new_keys)):
        kind = rel.split("/", 1)[0]
        if kind not in _EXACT:
            continue
        x, y = old_keys.get(rel, []), new_keys.get(rel, [])
        result.compared[rel] = min(len(x), len(y))
        if len(x) != len(y):
            result.differences.append(
                f"{rel}: {len(x)} messages in the old log, {len(y)} in the new"
            )
        for i, (p, q) in enumerate(zip(x, y, strict=False)):
            if p != q:
                result.differences.append(f"{rel}: message {i} differs")
                break
    for robot in sorted(set(a.gains) | set(b.gains)):
        ga, gb = a.gains.get(robot), b.gains.get(robot)
        result.compared[f"agent/{robot}/gains"] = 1
        if ga is None or gb is None:
            result.differences.append(f"agent/{robot}/gains: missing in one log")
        elif (ga.method, ga.K, ga.P, _strip(ga.certificate)) != (
            gb.method,
            gb.K,
            gb.P,
            _strip(gb.certificate),
        ):
            result.differences.append(f"agent/{robot}/gains: K, P or the certificate differ")
    ev_a = sorted((e.k, e.kind, e.robot or "") for e in a.events)
    ev_b = sorted((e.k, e.kind, e.robot or "") for e in b.events)
    result.compared["events"] = min(len(ev_a), len(ev_b))
    if ev_a != ev_b:
        result.differences.append(f"events differ: {len(ev_a)} vs {len(ev_b)} (tick, kind, robot)")
    return result


def rerun(path: Path, out_dir: Path) -> RerunResult:
    """Run the log's scenario again (lockstep, recording on) and compare the logs."""
    old = open_log(path)
    rec = load_run(old)
    if rec.clock == "realtime":
        raise RerunError(
            "the recorded run used the realtime clock; only lockstep runs reproduce bit for bit"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario_path = out_dir / "scenario.toml"
    scenario_path.write_text(old.scenario_text)
    meta = old.run
    noise_free = bool(meta.get("noise_free")) and not rec.scenario.sensors.is_noise_free
    options = LaunchOptions(
        out_dir=out_dir, run_id=rec.run, seed=rec.scenario.sim.seed, noise_free=noise_free
    )
    launch(scenario_path, load_scenario(scenario_path), options)
    result = compare_logs(old, open_log(out_dir / "session.mcap"))
    result.new_log = out_dir / "session.mcap"
    return result
