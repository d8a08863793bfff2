"""One factor for every real-time wait in the tests.

``SKYFORM_TEST_SLOWDOWN`` (default 1) multiplies each test's timeout (pytest-timeout's,
through ``tests/conftest.py``) and each deadline a test waits on (:func:`slow`,
:func:`eventually`), so the
suite that passes on an idle machine passes on a loaded one (a busy laptop, a shared CI
runner) with ``SKYFORM_TEST_SLOWDOWN=3``. What is asserted never scales: a wait only
gives the system longer to get there.
"""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import Callable

__all__ = ["SLOWDOWN", "eventually", "slow"]


def _factor() -> float:
    raw = os.environ.get("SKYFORM_TEST_SLOWDOWN", "1")
    try:
        f = float(raw)
    except ValueError:
        f = math.nan
    if not (math.isfinite(f) and 1.0 <= f <= 100.0):
        raise SystemExit(f"SKYFORM_TEST_SLOWDOWN={raw!r}: a number from 1 to 100")
    return f


SLOWDOWN = _factor()


def slow(seconds: float) -> float:
    """``seconds`` of real-time waiting, scaled by SKYFORM_TEST_SLOWDOWN."""
    return seconds * SLOWDOWN


async def eventually(
    pred: Callable[[], bool], within: float, what: str = "condition", every: float = 0.02
) -> None:
    """Poll ``pred`` every ``every`` s until it holds; AssertionError after ``within`` s
    (scaled by SKYFORM_TEST_SLOWDOWN)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + slow(within)
    while not pred():
        if loop.time() >= end:
            raise AssertionError(f"{what} did not happen within {slow(within):g} s")
        await asyncio.sleep(every)
