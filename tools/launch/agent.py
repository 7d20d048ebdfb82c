"""What one ``platoon agent`` process does, once its options are parsed.

One record, :class:`AgentCommand`, holds the options of one agent process. The
``platoon agent`` command builds it from its command line; the launcher builds one per
robot, and either starts it as a command line (:meth:`AgentCommand.argv`, ``--agent-start
exec``) or hands it to the agent template, whose forked child runs :func:`agent_main` on
it (``--agent-start fork``, :mod:`platoon.tools.launch.template`). Both then run the same
code: :func:`serve_agent`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import click

from platoon.protocol.constants import DEFAULT_FETCH_TIMEOUT_S
from platoon.protocol.scenario import Scenario, scenario_with_overrides
from platoon.tools.bus.endpoints import DEFAULT_CONNECT_TIMEOUT_S
from platoon.tools.launch.children import platoon_exe

__all__ = ["AgentCommand", "agent_main", "serve_agent"]


@dataclass(frozen=True)
class AgentCommand:
    """The options of one agent process (``platoon agent --help`` documents each)."""

    robot: str
    scenario: str | None = None
    connect: tuple[str, ...] = ()
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S
    secure: str | None = None
    run: str | None = None
    controller: str | None = None
    seed: int | None = None
    noise_free: bool = False
    fetch_timeout_s: float = DEFAULT_FETCH_TIMEOUT_S
    verbose: bool = False

    def argv(self) -> list[str]:
        """The ``platoon agent …`` command line that runs this agent from scratch."""
        argv = [platoon_exe(), "agent", "--robot", self.robot]
        for endpoint in self.connect:
            argv += ["--connect", endpoint]
        argv += ["--connect-timeout", repr(self.connect_timeout_s)]
        if self.run is not None:
            argv += ["--run", self.run]
        if self.scenario is not None:
            argv.append(self.scenario)
        if self.seed is not None:
            argv += ["--seed", str(self.seed)]
        if self.noise_free:
            argv.append("--noise-free")
        if self.secure is not None:
            argv += ["--secure", self.secure]
        if self.controller is not None:
            argv += ["--controller", self.controller]
        if self.fetch_timeout_s != DEFAULT_FETCH_TIMEOUT_S:
            argv += ["--fetch-timeout", repr(self.fetch_timeout_s)]
        if self.verbose:
            argv.append("-v")
        return argv

    def title(self) -> str:
        """What ``ps`` shows of a forked agent: its command line, ``platoon`` first."""
        return " ".join(["platoon", *self.argv()[1:]])

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AgentCommand:
        """The inverse of :meth:`to_dict` (a template request's JSON)."""
        return cls(**{**data, "connect": tuple(data.get("connect", ()))})

    def load_scenario(self) -> Scenario | None:
        """The scenario file with ``--seed`` and ``--noise-free``, or None (fetch it)."""
        if self.scenario is None:
            return None
        return scenario_with_overrides(self.scenario, self.seed, self.noise_free)


def serve_agent(cmd: AgentCommand, scenario: Scenario | None = None) -> None:
    """Run one agent until its world stops the run (:func:`platoon.agents.process.serve`).

    ``scenario``: the already loaded ``cmd.load_scenario()``, if the caller has it.
    """
    from platoon.agents.process import AgentOptions, serve
    from platoon.tools.bus.config import client_config
    from platoon.tools.bus.endpoints import default_endpoint
    from platoon.tools.bus.security import robot_identity

    if scenario is None:
        scenario = cmd.load_scenario()
    secure = None if cmd.secure is None else Path(cmd.secure)
    conf = client_config(
        list(cmd.connect) or [default_endpoint(secure)],
        timeout_s=cmd.connect_timeout_s,
        secure=secure,
        identity=None if secure is None else robot_identity(cmd.robot),
    )
    opts = AgentOptions(
        robot=cmd.robot, run=cmd.run, fetch_timeout_s=cmd.fetch_timeout_s, controller=cmd.controller
    )
    serve(conf, opts, scenario, status=lambda w: click.echo(f"platoon-agent {cmd.robot}: {w}"))


def agent_main(cmd: AgentCommand, scenario: Scenario | None = None) -> None:
    """:func:`serve_agent`, with what it raises turned into one line and an exit status
    (``SystemExit``), as the command line does."""
    from platoon.tools.exits import exit_on_error

    with exit_on_error(f"agent {cmd.robot}: "):
        serve_agent(cmd, scenario)
