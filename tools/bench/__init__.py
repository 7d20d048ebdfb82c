"""``platoon bench``: the figures (:mod:`.runner`) and the platoons they measure."""

__all__ = ["BenchError"]


class BenchError(RuntimeError):
    """A measurement could not be taken; the message says which and why."""
