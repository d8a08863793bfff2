"""Small helpers for the messages an operator reads (no I/O)."""

from __future__ import annotations

__all__ = ["counted"]


def counted(n: int, noun: str, plural: str | None = None) -> str:
    """``"1 drone"``, ``"3 drones"``: ``n`` and the noun in the number that goes with it."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"
