"""Independent, named random streams derived from the scenario seed.

Every random draw in the world comes from a stream named for what it models, for
example ``sensor/f1/position``. Streams are derived with :class:`numpy.random.SeedSequence`
from ``(seed, name)``, so adding a robot, a sensor or (later) a fault stream never
changes the draws of any other stream.
"""

from __future__ import annotations

import numpy as np

__all__ = ["named_stream"]


def named_stream(seed: int, name: str) -> np.random.Generator:
    """Return the generator of stream ``name`` under scenario ``seed``.

    Parameters
    ----------
    seed : int
        The scenario seed (``sim.seed``), a non-negative integer.
    name : str
        Stable stream name. Its UTF-8 bytes form the ``spawn_key``, so distinct names
        give statistically independent streams and the mapping never depends on the
        order in which streams are created.

    Returns
    -------
    numpy.random.Generator
        A PCG64 generator.
    """
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    sequence = np.random.SeedSequence(entropy=seed, spawn_key=tuple(name.encode("utf-8")))
    return np.random.Generator(np.random.PCG64(sequence))
