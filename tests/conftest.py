"""Shared fixtures: the no-leaked-process guard."""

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


def pytest_configure(config: pytest.Config) -> None:
    """Refuse to test an installed copy: the suite must exercise this working tree.

    The README's test command installs the project in editable mode, so ``platoon`` is
    imported from the folders next to ``tests/``; a stale non-editable install would
    silently test other code.
    """
    import platoon
    import platoon.protocol

    root = Path(__file__).resolve().parent.parent
    for module, folder in ((platoon, root / "platoon"), (platoon.protocol, root / "protocol")):
        where = Path(module.__file__ or "").resolve().parent
        if where != folder:
            raise pytest.UsageError(
                f"{module.__name__} is imported from {where}, not from this working tree "
                f"({folder}); install it in editable mode: pip install -e '.[test]'"
            )
