"""One tick of a run: the code that the in-process reference and the world process share.

A tick ``k`` has three phases; only the transport between the first two differs between
the reference (a function call per robot) and the world process (Zenoh):

1. :meth:`Ticker.measure` — the world measures every robot and the measurements cross
   their ``meas`` links (:mod:`platoon.world.channel`); each robot that can receive reads
   its newest one, which its wire validation accepts or rejects (:class:`Reading`).
2. The agents answer; each reply enters its ``cmd`` link with :meth:`Ticker.send_command`
   (in lockstep after the wait, in robot-id order; in realtime as it arrives).
3. :meth:`Ticker.apply` — each robot's newest effective command is resolved by the loss
   policy (:mod:`platoon.world.actuator`), recorded, and applied over ``[t_k, t_{k+1})``
   (:meth:`platoon.world.world.World.step`).

Everything a run records per tick goes into :attr:`Ticker.trajectory` here, once, so a
lockstep run and the reference cannot differ in what they write.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from msgspec.structs import replace

from platoon.protocol.errors import StepContractError
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.world.actuator import Actuator, Applied
from platoon.world.channel import Channel, FaultEvent, Item
from platoon.world.schedule import ProcessAction, process_actions
from platoon.world.world import Status, World

__all__ = ["RECORD_FLUSH_TICKS", "Reading", "Resolved", "Ticker"]

#: Ticks between two writes of the kept measurements and replies into the trajectory: one
#: batch is vectorised (a list append costs a tenth of a row assignment), and the batches
#: bound what is kept as objects (at the end of a run, 32 robots × 6000 ticks of messages
#: held 380 MiB; 256 ticks of them hold about 16 MiB).
RECORD_FLUSH_TICKS = 256


@dataclass(frozen=True, slots=True)
class Reading:
    """What one robot's agent reads at a tick.

    Attributes
    ----------
    robot : str
        The robot.
    item : Item
        The newest measurement that arrived on its link.
    valid : bool
        Whether the agent's wire validation accepts it (a corrupted one is rejected, and
        no reply is due).
    extra : tuple of Item
        Duplicates and overtaken measurements that arrived too, which the agent discards.
    """

    robot: str
    item: Item
    valid: bool
    extra: tuple[Item, ...]


@dataclass(frozen=True, slots=True)
class Resolved:
    """The command one robot applied over a step, and whether its link rejected one."""

    robot: str
    applied: Applied
    rejected: bool


def _ignore(event: FaultEvent) -> None:
    """The fault-event sink of a run that publishes none (the in-process reference)."""


class Ticker:
    """The world, the channel, the loss policy and the record of one run, tick by tick.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (overrides applied).
    policy : {"hold-brake", "abort"}
        What a robot without a fresh command gets (:class:`~platoon.world.actuator.Actuator`).
    hold_s : float
        Sim seconds a robot holds its last command before braking.
    on_fault : callable, optional
        Called with every :class:`~platoon.world.channel.FaultEvent` the channel applies.
    lead_in_payload : bool
        Set each follower's ``Measurement.lead_k`` in what it is handed (the world does:
        agents that wait for their predecessor's command read it; the in-process reference
        needs it only when one of its controllers takes that command, and skips its cost
        otherwise). The trajectory records it either way (``meas_lead``).

    Raises
    ------
    ValueError
        Unknown ``policy``.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        policy: str,
        hold_s: float,
        on_fault: Callable[[FaultEvent], None] | None = None,
        lead_in_payload: bool = True,
    ) -> None:
        self.world = World(scenario)
        self.robots = self.world.robot_ids
        dt = scenario.sim.dt
        # Hold time in whole ticks, so the comparison is exact.
        self.actuator = Actuator(policy, round(hold_s / dt), scenario.limits.accel, dt)
        self.channel = Channel.for_faults(
            self.robots, scenario.sim.seed, dt, scenario.faults, on_fault or _ignore
        )
        self.actions: dict[int, list[ProcessAction]] = process_actions(
            scenario.faults, dt, scenario.ticks
        )
        self.trajectory = Trajectory.for_scenario(scenario)
        #: Each follower's predecessor, for ``lead_k``.
        self.follows = {r.id: r.follows for r in scenario.robots if r.follows is not None}
        self.lead_in_payload = lead_in_payload
        #: The newest measurement each robot was handed that it will answer.
        self.handed: dict[str, int] = {}
        # What the agents received (and each one's lead_k) and sent, kept as they come and
        # written into the trajectory once (flush_records): a list append costs a tenth of
        # a row assignment.
        self._delivered: list[Measurement] = []
        self._leads: list[int] = []
        self._biased: list[bool] = []
        self._replies: list[Command] = []

    @property
    def k(self) -> int:
        """The current tick."""
        return self.world.k

    @property
    def running(self) -> bool:
        """Whether ticks remain (the world is neither finished nor failed)."""
        return self.world.status is Status.RUNNING

    def process_actions(self) -> list[ProcessAction]:
        """The process faults (kill, restart, freeze, thaw) scheduled for this tick."""
        return self.actions.get(self.world.k, [])

    def measure(
        self, receiving: Callable[[str], bool], answering: Callable[[str], bool] | None = None
    ) -> list[Reading]:
        """Phase 1: measure, send every measurement over its link, read what arrives.

        Each follower's measurement then carries ``lead_k`` (unless ``lead_in_payload`` is
        off: the record has it then, the payload not): the tick of the newest valid
        measurement its predecessor was handed and will answer (now or at an earlier tick).

        Parameters
        ----------
        receiving : callable
            ``receiving(robot)``: whether an agent is there to read (a killed or lost one
            is not; what arrives for it is dropped unread).
        answering : callable, optional
            ``answering(robot)``: whether that agent answers what it reads (a frozen one
            does not) [default: every one that reads].

        Returns
        -------
        list of Reading
            In robot-id order, one per robot that received something.
        """
        k = self.world.k
        channel = self.channel
        channel.begin_tick(k)
        for m in self.world.measure():
            channel.send_meas(k, m)
        readings = []
        for robot in self.robots:
            got = channel.deliver(k, robot)
            if got.newest is None or not receiving(robot):
                continue
            valid = channel.accept_meas(k, robot, got.newest)
            readings.append(Reading(robot, got.newest, valid, got.extra))
        valid = [r for r in readings if r.valid]
        # Overtaken and duplicated measurements reach the agent too (it discards them):
        # recorded, as a log records them, unless their payload cannot be decoded (NaN).
        extra = [x for r in readings for x in r.extra if x.corrupted != "nan"]
        self._delivered += [r.item.payload for r in valid]  # type: ignore[misc]
        self._delivered += [x.payload for x in extra]  # type: ignore[misc]
        self._biased += [r.item.corrupted is not None for r in valid]
        self._biased += [x.corrupted is not None for x in extra]
        if not self.follows:
            self._leads += [-1] * (len(valid) + len(extra))
            return readings
        handed = self.handed
        for r in valid:
            if answering is None or answering(r.robot):
                handed[r.robot] = r.item.msg_k
        follows = self.follows
        self._leads += [handed.get(follows.get(r.robot, ""), -1) for r in valid]
        self._leads += [-1] * len(extra)  # handed on as they were sent: no lead_k
        if not self.lead_in_payload:
            return readings
        return [self._with_lead(r, handed) for r in readings]

    def _with_lead(self, reading: Reading, handed: dict[str, int]) -> Reading:
        """``reading`` with its measurement's ``lead_k`` set (followers only)."""
        pred = self.follows.get(reading.robot)
        if pred is None:
            return reading
        item = reading.item
        meas = replace(item.payload, lead_k=handed.get(pred, -1))  # type: ignore[arg-type]
        return Reading(
            reading.robot,
            Item(item.msg_k, meas, item.corrupted, item.copy),
            reading.valid,
            reading.extra,
        )

    def send_command(self, cmd: Command) -> None:
        """Phase 2: an agent's reply enters its robot's command link at this tick."""
        self.channel.send_cmd(self.world.k, cmd)

    def record_replies(self, cmds: Iterable[Command]) -> None:
        """Record commands as their agents sent them (every one received, sent on or not)."""
        self._replies.extend(cmds)

    def flush_records(self) -> None:
        """Write the measurements and replies recorded so far into :attr:`trajectory`."""
        self.trajectory.record_measurements(self._delivered, self._leads, self._biased)
        self._delivered.clear()
        self._leads.clear()
        self._biased.clear()
        # The world process records replies from its subscriber's thread: take the ones
        # kept so far and delete only those (one slice each, atomic under the GIL), so one
        # that arrives meanwhile stays for the next flush.
        n = len(self._replies)
        self.trajectory.record_replies(self._replies[:n])
        del self._replies[:n]

    def apply(self, on_resolved: Callable[[Resolved], None] | None = None) -> None:
        """Phase 3: resolve, record and apply every robot's command; advance one tick.

        Parameters
        ----------
        on_resolved : callable, optional
            Called with each robot's :class:`Resolved`, in robot-id order, before the step
            (so at tick ``k``, for events and counters).

        Raises
        ------
        platoon.world.actuator.PolicyAbort
            The ``abort`` policy met a robot without a fresh command.
        platoon.protocol.errors.StepContractError
            The world rejected the step.
        """
        world = self.world
        k = world.k
        traj = self.trajectory
        state = world.plant._state
        traj.state[k] = state
        commands: dict[str, Command] = {}
        for col, robot in enumerate(self.robots):
            new = self.channel.take_command(k, robot)
            applied = self.actuator.apply(
                k, robot, new.cmd, new.msg_k, new.tainted, float(state[col, 3])
            )
            commands[robot] = applied.cmd
            traj.record_command(k, col, applied.cmd, applied.mode, applied.age, applied.tainted)
            if on_resolved is not None:
                on_resolved(Resolved(robot, applied, new.rejected))
        status = world.step(commands)
        if status.status is Status.FAILED:
            raise StepContractError(status.message)
        a_applied, w_applied = world.last_applied  # type: ignore[misc]
        traj.cmd[k, :, 0] = a_applied
        traj.cmd[k, :, 1] = w_applied
        if (k + 1) % RECORD_FLUSH_TICKS == 0:
            self.flush_records()

    def record_final_state(self) -> None:
        """Record the state after the last step (row ``ticks`` of the trajectory), and the
        measurements and replies (:meth:`flush_records`)."""
        self.trajectory.state[self.world.k] = self.world.plant._state
        self.flush_records()
