"""An async context manager over a pair of coroutines: ``aopen()`` and ``aclose()``.

Every link, server and child process in the project is used as ``async with x:``; a
subclass says how it opens and how it closes, not the context-manager protocol again.
"""

from __future__ import annotations

from types import TracebackType
from typing import Self

__all__ = ["AsyncResource"]


class AsyncResource:
    """``async with r:`` awaits ``r.aopen()`` and, however the block ends, ``r.aclose()``.

    An ``aopen()`` that raises must leave nothing open: ``aclose()`` is not called then.
    """

    async def aopen(self) -> None:
        """Acquire what the resource holds (nothing by default)."""

    async def aclose(self) -> None:
        """Release what the resource holds (nothing by default)."""

    async def __aenter__(self) -> Self:
        await self.aopen()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()
