"""Suite-wide: every test's timeout scaled by SKYFORM_TEST_SLOWDOWN (tests/support/timing.py)."""

from __future__ import annotations

import pytest

import shared.mavlink_dialect  # noqa: F401  (MAVLink 2 for the tests and every subprocess)
from tests.support.timing import SLOWDOWN


def pytest_configure(config: pytest.Config) -> None:
    if SLOWDOWN != 1.0 and getattr(config.option, "timeout", None):
        config.option.timeout = float(config.option.timeout) * SLOWDOWN


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    if SLOWDOWN == 1.0:
        return
    for item in items:
        mark = item.get_closest_marker("timeout")
        if mark is not None and mark.args:
            # prepended: the closest marker is the scaled one
            item.add_marker(pytest.mark.timeout(float(mark.args[0]) * SLOWDOWN), append=False)
