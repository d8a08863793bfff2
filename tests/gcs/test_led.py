"""The live LED colour in the fleet protocol: optional on the wire (old payloads still
validate, in the batch decoder too), kept by the fleet table and served by GET /fleet."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import pytest
from pydantic import ValidationError

from gcs.fleet import FleetRegistry
from gcs.settings import BrokerUrl
from gcs.telemetry_in import TelemetryIn
from shared.fleet_protocol import Telemetry, Topics
from tests.support.agents import SimAgent, running_agents
from tests.support.gcs import wait_fleet
from tests.support.mqtt_frames import FakeTransport, publish

OLD = b'{"v":1,"sysid":3,"t":1.0,"state":"show","pos":[1.0,2.0,3.0],"preflight_ok":true}'
"""A telemetry payload from an agent that predates the ``led`` field."""


def test_round_trip_with_and_without_led() -> None:
    with_led = Telemetry(sysid=3, t=1.0, led=(255, 128, 0))
    back = Telemetry.model_validate_json(with_led.encode())
    assert back == with_led
    assert back.led == (255, 128, 0)
    assert json.loads(with_led.encode())["led"] == [255, 128, 0]
    without = Telemetry(sysid=3, t=1.0)
    assert Telemetry.model_validate_json(without.encode()).led is None
    old = Telemetry.model_validate_json(OLD)
    assert old.led is None
    assert old.pos == (1.0, 2.0, 3.0)
    for bad in ([256, 0, 0], [-1, 0, 0], [1, 2]):
        with pytest.raises(ValidationError):
            Telemetry.model_validate({"sysid": 3, "t": 1.0, "led": bad})


def test_batch_decoder_takes_old_and_new_payloads_together() -> None:
    reg = FleetRegistry(now=lambda: 100.0)
    t = TelemetryIn(BrokerUrl(), reg, "gcs-tel")
    t.connection_made(FakeTransport())
    new = Telemetry(sysid=4, t=1.0, led=(0, 0, 255)).encode()
    t.data_received(
        publish(Topics.vehicle(3, "telemetry"), OLD) + publish(Topics.vehicle(4, "telemetry"), new)
    )
    assert t.bad_messages == 0
    assert reg.ingested == 2
    v3, v4 = reg.get(3), reg.get(4)
    assert v3 is not None
    assert v4 is not None
    assert (v3.led, v4.led) == (None, (0, 0, 255))
    body = json.loads(reg.fleet_json())
    assert [v["led"] for v in body] == [None, [0, 0, 255]]
    assert body == [v.model_dump(mode="json") for v in reg.views()]


@pytest.mark.broker
@pytest.mark.network
@pytest.mark.timeout(30)
async def test_fleet_serves_live_led(any_broker: Any, make_gcs: Callable[..., Any]) -> None:
    agents = [SimAgent(21, (0.0, 0.0, 0.0), led=(10, 200, 30)), SimAgent(22, (1.0, 0.0, 0.0))]
    async with make_gcs(any_broker.port) as client, running_agents(agents, any_broker.port):
        await wait_fleet(client, 2, lambda v: True)
        fleet = (await client.get("/fleet")).json()
        assert {v["sysid"]: v["led"] for v in fleet} == {21: [10, 200, 30], 22: None}
        agents[0].led = (255, 0, 255)  # the colour changes: /fleet follows
        await wait_fleet(client, 1, lambda v: v["led"] == [255, 0, 255])
