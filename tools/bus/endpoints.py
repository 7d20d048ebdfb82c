"""Where the world listens and clients connect when nothing else is said.

Kept apart from :mod:`platoon.tools.bus.config` so that the command-line options can show
these defaults without importing Zenoh at start-up.
"""

from __future__ import annotations

from typing import Final

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_S",
    "DEFAULT_ENDPOINT",
    "DEFAULT_SECURE_ENDPOINT",
    "default_endpoint",
]

#: Where the world listens and agents connect when nothing else is said.
DEFAULT_ENDPOINT: Final[str] = "tcp/127.0.0.1:7447"
#: The same with ``--secure``, which needs TLS.
DEFAULT_SECURE_ENDPOINT: Final[str] = "tls/127.0.0.1:7447"
#: Wall seconds a client keeps trying to reach the world's endpoint before it gives up.
DEFAULT_CONNECT_TIMEOUT_S: Final[float] = 10.0


def default_endpoint(secure: object) -> str:
    """The endpoint used when none is given: TLS with ``--secure``, TCP without."""
    return DEFAULT_ENDPOINT if secure is None else DEFAULT_SECURE_ENDPOINT
