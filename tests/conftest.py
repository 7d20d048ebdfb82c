"""Shared fixtures: the no-leaked-process guard, and one recorded distributed run."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest


@pytest.fixture(autouse=True)
def no_leaked_children() -> Iterator[None]:
    """Fail the test if any child process it started outlives it."""
    me = psutil.Process(os.getpid())
    before = {p.pid for p in me.children(recursive=True)}
    yield
    leaked = [p for p in me.children(recursive=True) if p.pid not in before]
    for p in leaked:
        p.kill()
    assert not leaked, f"child processes outlived the test: {[(p.pid, p.name()) for p in leaked]}"


@pytest.fixture(autouse=True)
def reserved_ports_released() -> Iterator[None]:
    """Release the ports the test reserved (helpers.reserve_endpoint) once it ends."""
    from helpers import RESERVED_PORTS

    yield
    RESERVED_PORTS.close()


def pytest_configure(config: pytest.Config) -> None:
    """Refuse to test an installed copy: the suite must exercise this working tree.

    The README's test command installs the project in editable mode, so ``platoon`` is
    imported from the folders next to ``tests/``; a stale non-editable install would
    silently test other code.
    """
    import platoon
    import platoon.protocol

    root = Path(__file__).resolve().parent.parent
    folders = ((platoon, root / "src" / "platoon"), (platoon.protocol, root / "protocol"))
    for module, folder in folders:
        where = Path(module.__file__ or "").resolve().parent
        if where != folder:
            raise pytest.UsageError(
                f"{module.__name__} is imported from {where}, not from this working tree "
                f"({folder}); install it in editable mode: pip install -e '.[test]'"
            )


@pytest.fixture(scope="session")
def recorded_case2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The output directory of one real 5 s distributed run of case 2, recorded.

    World, recorder and three agents as separate processes on a loopback Zenoh bus; a
    window of 50 % command loss on f2 (1–2 s) puts fault messages and held ticks in the
    log. It holds ``session.mcap``, ``trajectory.npz``, ``summary.json`` and ``world.json``.
    Shared by the tests that read a log (export, recording, replay), once per worker.
    """
    from helpers import run_cli, short_scenario

    tmp = tmp_path_factory.mktemp("recorded-case2")
    scenario = short_scenario(tmp, "paper-5.2-formation-case2-printed", 5.0)
    with scenario.open("a") as f:
        f.write(
            '\n[[fault]]\nlink = "cmd"\nrobot = "f2"\nkind = "drop"\np = 0.5\n'
            "start = 1.0\nend = 2.0\n"
        )
    res = run_cli(
        "run", "--allow-not-verified", str(scenario), "--out", str(tmp / "out"), "-q", "--no-plots"
    )
    assert res.returncode == 0, res.stderr
    assert (tmp / "out" / "session.mcap").is_file()
    return tmp / "out"
