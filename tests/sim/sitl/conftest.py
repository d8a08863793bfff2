"""Fixtures for the SITL tests: pymavlink clients that are always closed."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from tests.sim.sitl.helpers import Client


@pytest.fixture
def make_client() -> Iterator[Callable[..., Client]]:
    made: list[Client] = []

    def make(port: int, sysid: int = 255, signing_key: bytes | None = None) -> Client:
        c = Client(port, sysid, signing_key)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()
