"""Fixtures for the SITL tests: pymavlink clients that are always closed."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from sim.sitl import SimFleet
from tests.sim.sitl.helpers import Connect
from tests.support.sitl_client import Client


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


@pytest.fixture
def connect(make_client: Callable[..., Client]) -> Connect:
    """``await connect(fleet, link=0)``: a client on vehicle 1's API (0) or GCS (1) port that
    has said hello and heard a HEARTBEAT."""

    async def go(fleet: SimFleet, link: int = 0) -> Client:
        c = make_client(fleet.api_ports[0] if link == 0 else fleet.gcs_ports[0])
        c.hello()
        await c.recv("HEARTBEAT")
        return c

    return go
