"""The Docker files, checked by structure: Docker cannot run on the development machines.

Every service of ``docker/compose.yaml`` must be a ``platoon`` invocation that the CLI
accepts, the agents must be exactly the scenario's robots, every client must reach the
world's endpoint, and the recorder must write into the volume.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import click
import pytest
import yaml
from helpers import ROOT, run_cli

from platoon.protocol.scenario import load_scenario
from platoon.tools.cli import cli

COMPOSE = ROOT / "docker" / "compose.yaml"
DOCKERFILE = ROOT / "docker" / "Dockerfile"


@pytest.fixture(scope="module")
def services() -> dict[str, dict[str, Any]]:
    data = yaml.safe_load(COMPOSE.read_text())
    return data["services"]


def _option(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1]


def _mounts(service: dict[str, Any]) -> dict[str, str]:
    """Volume name -> mount point inside the container."""
    return dict(v.split(":", 1) for v in service.get("volumes", []))


def test_every_service_is_a_platoon_command_the_cli_accepts(
    services: dict[str, dict[str, Any]],
) -> None:
    for name, service in services.items():
        argv = [str(a) for a in service["command"]]
        command = cli.get_command(click.Context(cli), argv[0])
        assert command is not None, f"{name}: no platoon command {argv[0]!r}"
        # Parses every option and argument as `platoon` would, without running it.
        command.make_context(argv[0], argv[1:])
        res = run_cli(*argv, "--help")
        assert res.returncode == 0, (name, res.stderr)


def test_the_agents_are_the_scenarios_robots(services: dict[str, dict[str, Any]]) -> None:
    world = [str(a) for a in services["world"]["command"]]
    scenario = load_scenario(ROOT / world[1])
    agents = {
        n: [str(a) for a in s["command"]] for n, s in services.items() if s["command"][0] == "agent"
    }
    robots = {_option(argv, "--robot") for argv in agents.values()}
    assert robots == {r.id for r in scenario.robots}
    assert set(agents) == {f"agent-{r.id}" for r in scenario.robots}


def test_every_client_reaches_the_world_of_the_same_run(
    services: dict[str, dict[str, Any]],
) -> None:
    world = [str(a) for a in services["world"]["command"]]
    port = _option(world, "--listen").rsplit(":", 1)[1]
    run = _option(world, "--run")
    assert port in [str(p) for p in services["world"]["expose"]]
    for name, service in services.items():
        if name == "world":
            continue
        argv = [str(a) for a in service["command"]]
        assert _option(argv, "--connect") == f"tcp/world:{port}", name
        assert _option(argv, "--run") == run, name
        assert "world" in service["depends_on"], name


def test_the_recorder_and_the_world_write_into_the_volume(
    services: dict[str, dict[str, Any]],
) -> None:
    volumes = yaml.safe_load(COMPOSE.read_text())["volumes"]
    rec = services["recorder"]
    argv = [str(a) for a in rec["command"]]
    ((volume, mount),) = _mounts(rec).items()
    assert volume in volumes
    assert Path(_option(argv, "-o")).is_relative_to(mount)
    assert Path(_option(argv, "--stats")).is_relative_to(mount)
    world = services["world"]
    out = Path(_option([str(a) for a in world["command"]], "--out"))
    assert _mounts(world) == {volume: mount} and out.is_relative_to(mount)
    assert "--expect-recorder" in world["command"]


def test_the_dockerfile_installs_the_project_and_runs_platoon() -> None:
    text = DOCKERFILE.read_text()
    assert 'ENTRYPOINT ["platoon"]' in text
    # Every folder the package is built from (pyproject's package-dir), and the scenarios.
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"
    ]
    for folder in (*package_dir.values(), "scenarios"):
        assert f"COPY {folder}/ {folder}/" in text, folder
    assert "pip install ." in text
    assert "VOLUME /data" in text
