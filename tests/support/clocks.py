"""Hand-driven clocks for tests that step time themselves."""

from __future__ import annotations

__all__ = ["Clocks"]


class Clocks:
    """A monotonic and a wall clock (s) that move only when :meth:`advance` is called."""

    def __init__(self, mono: float = 1000.0, wall: float = 1.75e9) -> None:
        self.mono = mono
        self.wall = wall
        """UTC seconds since the epoch"""

    def advance(self, s: float) -> None:
        self.mono += s
        self.wall += s
