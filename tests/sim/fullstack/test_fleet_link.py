"""The full-stack rehearsal's fleet link: per-run credentials and the broker of --mqtt."""

from __future__ import annotations

import socket

import pytest

from sim.fullstack.fleet_link import broker, ephemeral_fleet

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]


def test_ephemeral_credentials_one_login_and_key_per_vehicle() -> None:
    fleet, creds = ephemeral_fleet(3)
    assert sorted(creds) == [1, 2, 3]
    assert len({c.username for c in creds.values()} | {fleet.gcs.username}) == 4


async def test_each_broker_kind_and_its_logins() -> None:
    fleet, _ = ephemeral_fleet(2)
    async with broker("embedded", fleet) as (url, child):
        assert url.embedded
        assert child is None
        assert url.username == fleet.gcs.username
    async with broker("mqtt://127.0.0.1:18830", fleet) as (url, child):
        assert (url.port, url.embedded, child) == (18830, False, None)
    async with broker("process", fleet) as (url, child):
        assert not url.embedded
        assert child is not None
        with socket.create_connection(("127.0.0.1", url.port), timeout=5.0):
            pass  # the broker process listens
    assert child.cpu_s is not None
    assert child.cpu_s >= 0.0
