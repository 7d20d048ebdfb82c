"""How a child process started by the launcher follows its parent.

Kept apart from the launcher so that ``platoon world`` and ``platoon agent`` can import it
without the launcher's heavy dependencies (the world process never loads cvxpy).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from pathlib import Path
from typing import Final

__all__ = [
    "DIE_WITH_PARENT_ENV",
    "STOP_GRACE_S",
    "die_with_parent",
    "platoon_exe",
    "python_module_argv",
]

#: Wall seconds a child gets to stop after SIGTERM before it is killed.
STOP_GRACE_S = 5.0

#: Environment variable with the launcher's pid, set for every child it starts.
DIE_WITH_PARENT_ENV: Final[str] = "PLATOON_DIE_WITH_PARENT"
_PR_SET_PDEATHSIG: Final[int] = 1


def platoon_exe() -> str:
    """The ``platoon`` command of this interpreter's environment (else the one on PATH)."""
    exe = Path(sys.executable).with_name("platoon")
    return str(exe) if exe.exists() else "platoon"


def python_module_argv(module: str, *args: str) -> list[str]:
    """``python -P -m MODULE ARGS`` with this interpreter.

    ``-m`` alone puts the working directory first on ``sys.path``, so a child could import
    another ``platoon`` than its parent's (run from the repository's root, a ``platoon/``
    folder there once hid the installed package: "No module named 'platoon.protocol'").
    ``-P`` (Python 3.11) leaves the working directory out and keeps ``PYTHONPATH``.
    """
    return [sys.executable, "-P", "-m", module, *args]


def die_with_parent() -> None:
    """Ask the kernel to SIGTERM this process when the launcher that started it dies.

    Only when the launcher set ``PLATOON_DIE_WITH_PARENT`` to its pid (Linux only);
    a process started by hand is unaffected.
    """
    parent = os.environ.get(DIE_WITH_PARENT_ENV)
    if not parent or not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if str(os.getppid()) != parent:  # the launcher died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)
