"""Fixtures for the browser tests: headless Chromium (:mod:`tests.support.dashboard`).

The skip without Chromium or Playwright is the fixture's, not this module's: a module-level
``pytest.skip`` in a conftest is a collection error, not a skip.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import TYPE_CHECKING

import pytest

from tests.support.dashboard import launch_browser

if TYPE_CHECKING:
    from playwright.async_api import Browser


@pytest.fixture
async def browser() -> AsyncIterator[Browser]:
    async with launch_browser() as b:
        yield b
