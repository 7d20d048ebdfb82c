"""The in-process reference run: the world and every robot's law in one process.

No bus is involved. This is the ground truth that the distributed runtime must
reproduce bit for bit: the same tick (:class:`platoon.world.ticker.Ticker`: the world, the
channel model and the loss policy) as the world process, and the same
:mod:`platoon.agents.control` laws, exchanging the same :mod:`platoon.protocol.messages`
records; only the transport differs (a function call instead of Zenoh).

Process faults are modelled by their effect: a killed agent answers nothing until its
restart, a frozen one nothing until it is thawed. A restarted agent starts afresh: a
stateless controller (the paper's law) is kept, any other is made again, as the restarted
agent makes it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from platoon.agents.build import Controller, build_controller
from platoon.protocol.constants import DEFAULT_HOLD_S, DEFAULT_POLICY
from platoon.protocol.messages import Command
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict.truth import fill_true_errors
from platoon.world.ticker import Ticker
from platoon.world.world import World

__all__ = ["InProcessRun", "run_in_process"]

#: Called with (ticks done, ticks total) about once per percent of the run.
ProgressFn = Callable[[int, int], None]


@dataclass
class InProcessRun:
    """Everything a run produced, for the summary, the files and the plots."""

    scenario: Scenario
    world: World
    controllers: dict[str, Controller]
    trajectory: Trajectory
    wall_time: float
    design_time: float
    faults: dict[str, dict[str, int]] = field(default_factory=dict)


def run_in_process(
    scenario: Scenario,
    progress: ProgressFn | None = None,
    *,
    policy: str = DEFAULT_POLICY,
    hold_s: float = DEFAULT_HOLD_S,
    controllers: dict[str, Controller] | None = None,
) -> InProcessRun:
    """Run ``scenario`` to the end in this process.

    Parameters
    ----------
    scenario : Scenario
        Validated scenario (apply seed overrides before calling).
    progress : callable, optional
        ``progress(done, total)``, called about once per percent.
    policy, hold_s
        The loss policy and hold time, as for the world process.
    controllers : dict, optional
        Controllers already built for this scenario (a sweep reuses them: the design
        does not depend on the seed or the faults).

    Returns
    -------
    InProcessRun

    Raises
    ------
    platoon.protocol.errors.DesignError
        If a robot's design fails (the message names the robot).
    platoon.protocol.errors.StepContractError
        If the world rejects a step.
    platoon.world.actuator.PolicyAbort
        The ``abort`` policy met a robot without a new command.
    """
    t0 = time.perf_counter()
    if controllers is None:
        controllers = {r.id: build_controller(scenario, r.id) for r in scenario.robots}
    design_time = time.perf_counter() - t0
    controllers = dict(controllers)
    steps, listeners = _wiring(controllers)
    v2v = any(listeners.values())
    ticker = Ticker(scenario, policy=policy, hold_s=hold_s, lead_in_payload=v2v)
    ticks = scenario.ticks
    rank = {rid: n for n, rid in enumerate(scenario.chain_order())}
    killed: set[str] = set()
    frozen: set[str] = set()
    every = max(1, ticks // 100)
    t_loop = time.perf_counter()
    while ticker.running:
        for act in ticker.process_actions():
            _model_process_action(act.action, act.robot, killed, frozen)
            if act.action == "restart" and not controllers[act.robot].law.stateless:
                controllers[act.robot] = build_controller(scenario, act.robot)
                steps, listeners = _wiring(controllers)
        readings = ticker.measure(lambda rid: rid not in killed, lambda rid: rid not in frozen)
        delivered = [r for r in readings if r.valid and r.robot not in frozen]
        if v2v:
            answers = {}
            for r in sorted(delivered, key=lambda r: rank[r.robot]):
                cmd = answers[r.robot] = steps[r.robot](r.item.payload)  # type: ignore[arg-type]
                for lead in listeners[r.robot]:
                    lead(cmd)
            answered = [answers[r.robot] for r in delivered]
        else:
            answered = [steps[r.robot](r.item.payload) for r in delivered]  # type: ignore[arg-type]
        ticker.record_replies(answered)
        for cmd in answered:
            ticker.send_command(cmd)
        ticker.apply()
        k = ticker.k
        if progress is not None and k % every == 0:
            progress(k, ticks)
    ticker.record_final_state()
    wall = time.perf_counter() - t_loop
    fill_true_errors(scenario, ticker.trajectory)
    return InProcessRun(
        scenario=scenario,
        world=ticker.world,
        controllers=controllers,
        trajectory=ticker.trajectory,
        wall_time=wall,
        design_time=design_time,
        faults=ticker.channel.counts(),
    )


def _wiring(
    controllers: dict[str, Controller],
) -> tuple[dict[str, Callable[..., Command]], dict[str, list[Callable[[Command], None]]]]:
    """Each robot's step, and the hooks its commands go to (vehicle-to-vehicle).

    A follower whose controller takes its predecessor's command is handed each command of
    the predecessor (the agent reads the predecessor's cmd key), so predecessors answer
    first when there are any.
    """
    steps = {rid: c.step for rid, c in controllers.items()}
    listeners = {
        rid: [c.lead for c in controllers.values() if c.lead is not None and c.follows == rid]
        for rid in controllers
    }
    return steps, listeners


def _model_process_action(action: str, robot: str, killed: set[str], frozen: set[str]) -> None:
    """The effect of a process fault on who answers (the reference has no processes)."""
    if action == "kill":
        killed.add(robot)
        frozen.discard(robot)
    elif action == "restart":
        killed.discard(robot)
    elif action == "freeze":
        frozen.add(robot)
    elif action == "thaw":
        frozen.discard(robot)
