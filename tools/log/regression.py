"""Regression replay: feed one agent's recorded measurements to a fresh controller.

``platoon replay FILE --agent ID`` builds robot ID's controller from the scenario in the
log (or ``--scenario``), gives it every recorded measurement of ID in order, and compares
each reply with the recorded command of the same tick, bit for bit (``a``, ``ω``, ``u``,
``u_fb``). A changed gain or control law shows as the first mismatch.

By default the controller is a real ``platoon agent`` process: this module then acts as a
minimal world on a private loopback endpoint (scenario queryable, world token, one
measurement at a time, ``stop`` at the end). ``--in-process`` calls the law directly.
"""

from __future__ import annotations

import secrets
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from platoon.agents.build import build_controller
from platoon.protocol.bus import DATA_QOS, MEAS_QOS, Inbox
from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import RunKeys
from platoon.protocol.messages import Command
from platoon.protocol.scenario import Scenario
from platoon.protocol.wire import EventMsg, MeasMsg, ProtocolError, ScenarioMsg, decode_cmd, encode
from platoon.tools.bus.config import hub_config, reserved_loopback_endpoint
from platoon.tools.launch.children import platoon_exe
from platoon.tools.log.reader import open_log
from platoon.tools.log.session import RecordedRun, load_run

__all__ = ["Mismatch", "RegressionResult", "regress"]

#: Wall seconds to wait for the agent's start-up and for each of its replies.
AGENT_STARTUP_S = 60.0
REPLY_TIMEOUT_S = 10.0


class RegressionError(PlatoonError, RuntimeError):
    """The regression replay could not run (no such robot, agent failed, timeout)."""


@dataclass(frozen=True)
class Mismatch:
    """The first tick where the fresh controller disagrees with the recording."""

    k: int
    expected: dict[str, Any]
    got: dict[str, Any] | None


@dataclass(frozen=True)
class RegressionResult:
    """Outcome of a regression replay."""

    robot: str
    compared: int
    mismatch: Mismatch | None

    @property
    def identical(self) -> bool:
        """True when every command matched bit for bit."""
        return self.mismatch is None and self.compared > 0


def _fields(cmd: Command) -> dict[str, Any]:
    return {"a": cmd.a, "omega": cmd.omega, "u": list(cmd.u), "u_fb": list(cmd.u_fb)}


def _same(a: Command, b: Command) -> bool:
    # Floats compared as floats: bit-identical except that 0.0 == -0.0, which no law here
    # can produce differently from the same inputs.
    return (a.k, a.a, a.omega, a.u, a.u_fb) == (b.k, b.a, b.omega, b.u, b.u_fb)


def regress(
    path: Path,
    robot: str,
    *,
    in_process: bool = False,
    scenario: Scenario | None = None,
    scenario_file: Path | None = None,
) -> RegressionResult:
    """Replay robot ``robot``'s recorded measurements to a fresh controller.

    Parameters
    ----------
    path : Path
        The session log.
    robot : str
        Which robot's agent to test.
    in_process : bool
        Call the control law directly instead of running a ``platoon agent`` process.
    scenario, scenario_file
        Build the controller from this scenario instead of the recorded one (to check a
        change); ``scenario_file`` is what the agent process is given.
    """
    rec = load_run(open_log(path))
    if robot not in {r.id for r in rec.scenario.robots}:
        ids = ", ".join(r.id for r in rec.scenario.robots)
        raise RegressionError(f"robot {robot!r} is not in the recorded scenario (ids: {ids})")
    measurements = rec.meas.get(robot, [])
    if not measurements:
        raise RegressionError(f"the log has no measurements of robot {robot}")
    recorded = {c.cmd.k: c.cmd for c in rec.cmds.get(robot, [])}
    scn = scenario if scenario is not None else rec.scenario
    if in_process:
        step = build_controller(scn, robot).step
        replies = (step(m.meas) for m in measurements)
        return _compare(robot, measurements, recorded, replies)
    return _regress_on_bus(rec, robot, measurements, recorded, scn, scenario_file)


def _compare(
    robot: str, measurements: list[MeasMsg], recorded: dict[int, Command], replies: Any
) -> RegressionResult:
    compared = 0
    for meas, got in zip(measurements, replies, strict=False):
        expected = recorded.get(meas.k)
        if expected is None:
            continue  # the recording has no reply for this tick (the agent was lost)
        compared += 1
        if got is None or not _same(expected, got):
            return RegressionResult(
                robot,
                compared,
                Mismatch(meas.k, _fields(expected), None if got is None else _fields(got)),
            )
    return RegressionResult(robot, compared, None)


def _regress_on_bus(
    rec: RecordedRun,
    robot: str,
    measurements: list[MeasMsg],
    recorded: dict[int, Command],
    scenario: Scenario,
    scenario_file: Path | None,
) -> RegressionResult:
    run = f"regress-{secrets.token_hex(3)}"
    keys = RunKeys(run)
    inbox = Inbox()
    with reserved_loopback_endpoint() as endpoint, zenoh.open(hub_config([endpoint])) as session:
        argv = [platoon_exe(), "agent", "--robot", robot, "--connect", endpoint, "--run", run]
        if scenario_file is not None:
            argv.append(str(scenario_file))
        served = ScenarioMsg(
            run=run,
            seq=0,
            k=0,
            text=scenario.text,
            source=str(scenario.source),
            seed=scenario.sim.seed,
            noise_free=scenario.sensors.is_noise_free,
        )
        queryable = session.declare_queryable(keys.scenario, inbox.sink("scenario_query"))
        cmd_sub = session.declare_subscriber(keys.cmd(robot), inbox.sink("cmd"))
        alive_sub = session.liveliness().declare_subscriber(
            keys.alive_agent(robot), inbox.sink("alive"), history=True
        )
        meas_pub = session.declare_publisher(keys.meas(robot), **MEAS_QOS)
        event_pub = session.declare_publisher(keys.events, **DATA_QOS)
        token = session.liveliness().declare_token(keys.alive_world)
        agent = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            _wait_alive(inbox, keys, served, agent)

            def replies() -> Any:
                for seq, m in enumerate(measurements):
                    meas_pub.put(encode(MeasMsg(run=run, seq=seq, meas=m.meas)))
                    yield _wait_reply(inbox, keys, served, robot, m.meas.k, agent)

            result = _compare(robot, measurements, recorded, replies())
            event_pub.put(
                encode(
                    EventMsg(
                        run=run,
                        seq=0,
                        k=measurements[-1].k,
                        kind="stop",
                        robot=None,
                        detail="regression replay finished",
                    )
                )
            )
            agent.wait(timeout=30)
            return result
        finally:
            if agent.poll() is None:
                agent.kill()
                agent.wait()
            for entity in (token, queryable, cmd_sub, alive_sub):
                entity.undeclare()


def _serve_query(query: zenoh.Query, keys: RunKeys, served: ScenarioMsg) -> None:
    with query:
        query.reply(keys.scenario, encode(served))


def _wait_alive(
    inbox: Inbox, keys: RunKeys, served: ScenarioMsg, agent: subprocess.Popen[str]
) -> None:
    deadline = time.monotonic() + AGENT_STARTUP_S
    while True:
        if agent.poll() is not None:
            err = (agent.stderr.read() if agent.stderr else "").strip().splitlines()
            raise RegressionError(
                f"the agent exited with status {agent.returncode}: {err[-1] if err else ''}"
            )
        got = inbox.get(min(0.5, max(0.0, deadline - time.monotonic())))
        if got is None:
            if time.monotonic() > deadline:
                raise RegressionError(f"the agent did not come up within {AGENT_STARTUP_S:g} s")
            continue
        tag, item = got
        if tag == "scenario_query":
            _serve_query(item, keys, served)
        elif tag == "alive" and item.kind == zenoh.SampleKind.PUT:
            return


def _wait_reply(
    inbox: Inbox,
    keys: RunKeys,
    served: ScenarioMsg,
    robot: str,
    k: int,
    agent: subprocess.Popen[str],
) -> Command | None:
    deadline = time.monotonic() + REPLY_TIMEOUT_S
    while True:
        got = inbox.get(max(0.0, deadline - time.monotonic()))
        if got is None:
            if agent.poll() is not None:
                raise RegressionError(
                    f"the agent exited with status {agent.returncode} during the replay"
                )
            return None  # no reply: reported as the mismatch
        tag, item = got
        if tag == "scenario_query":
            _serve_query(item, keys, served)
        elif tag == "cmd":
            try:
                msg = decode_cmd(item.payload.to_bytes(), run=keys.run, robot=robot)
            except ProtocolError as exc:
                raise RegressionError(f"the agent sent an invalid command: {exc}") from None
            if msg.cmd.k == k:
                return msg.cmd
