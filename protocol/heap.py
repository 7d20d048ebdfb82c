"""Keep Python's cyclic garbage collector off the per-tick path of a long-lived process.

Every process of a run builds its world before its loop: the imports (numpy, msgpack,
Zenoh; an agent also cvxpy, SciPy and Clarabel), the scenario and, in an agent, the LMI
design. Those objects live until the process exits, yet the collector's full collections
traverse all of them again and again while the loop runs: a native profile of an agent
put about a fifth of its CPU in ``gc_collect_main`` (docs/performance.md). Freezing them
moves them to the collector's permanent generation, which it never traverses; objects
made later are collected as before.
"""

from __future__ import annotations

import gc

__all__ = ["freeze_startup_heap"]


def freeze_startup_heap() -> None:
    """Move every object alive now out of the collector's reach.

    Call it once, at the end of a process's start-up, just before its loop. The objects
    are still freed by reference counting when released; only reference cycles among
    them would outlive their use, and start-up builds none that it drops (a
    ``gc.collect()`` at that point finds nothing to free, so none is made here: it would
    cost tens of milliseconds of start-up in every agent).
    """
    gc.freeze()
