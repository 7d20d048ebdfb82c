"""The live view: a running platoon served to the Foxglove app (``platoon view``).

:mod:`.scene` computes what is shown from the world's states and the scenario,
:mod:`.channels` turns it into Foxglove messages, and :mod:`.live` is the process: a
Zenoh client of the world and a Foxglove WebSocket server (docs/view.md).
"""

__all__ = ["DEFAULT_VIEW_HOST", "DEFAULT_VIEW_PORT"]

#: The Foxglove app's default connection is ws://localhost:8765.
DEFAULT_VIEW_PORT = 8765
#: The view serves on loopback unless told otherwise (its WebSocket is plain ws://).
DEFAULT_VIEW_HOST = "127.0.0.1"
