"""Shared fixtures: the no-leaked-process guard."""

from __future__ import annotations

import os
from collections.abc import Iterator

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
