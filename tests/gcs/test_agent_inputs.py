"""The agent's MQTT side against a real broker: malformed ground messages are logged and
ignored (never a crash, never a command), and the link keeps serving the next good one."""

from __future__ import annotations

import asyncio
import json
import math
from typing import Any

import aiomqtt
import pytest

from shared.fleet_protocol import Command, Topics
from tests.gcs.agents import SimAgent, running_agents

pytestmark = pytest.mark.timeout(60)

KEY = "ab" * 32
SHA = "cd" * 32

BAD_COMMANDS = [
    b"not json",
    b"\xff\xfe\x00",
    b"[]",
    b'{"id": "c1", "kind": "fly-away"}',
    b'{"id": "c2", "kind": "start", "at_utc": NaN}',  # a start time that is no time
    b'{"id": "c3", "kind": "start", "at_utc": 1e999}',
    b'{"id": "c4", "kind": "hold", "v": 2}',  # a protocol this agent does not speak
]


def _assign(**kw: Any) -> bytes:
    doc = {"id": "a1", "sysid": 7, "show_id": "s1", "sha256": SHA, "slot": 1}
    doc["neighbour_key"] = KEY
    doc.update(kw)
    return json.dumps(doc).encode()


BAD_ASSIGNMENTS = [
    _assign(neighbour_key="zz" * 32),  # not hex: the key could never be decoded
    _assign(neighbour_key="ab"),  # too short to sign with
    _assign(sha256="not-a-digest"),
    _assign(slot=0),
]


async def test_malformed_ground_messages_are_ignored(any_broker: Any) -> None:
    agent = SimAgent(7, (math.nan, 0.0, 0.0))  # the autopilot has no position estimate yet
    async with (
        running_agents([agent], any_broker.port),
        aiomqtt.Client("127.0.0.1", any_broker.port) as gcs,
    ):
        await gcs.subscribe(Topics.vehicle(7, "telemetry"))
        await gcs.subscribe(Topics.vehicle(7, "ack"))
        async with asyncio.timeout(10):
            async for msg in gcs.messages:
                if str(msg.topic).endswith("/telemetry"):
                    tel = json.loads(bytes(msg.payload))  # type: ignore[arg-type]
                    break
        assert tel["pos"] is None  # NaN is sent as "unknown", not as an invalid number
        for payload in BAD_COMMANDS:
            await gcs.publish(Topics.vehicle(7, "cmd"), payload, qos=1)
        for payload in BAD_ASSIGNMENTS:
            await gcs.publish(Topics.vehicle(7, "assign"), payload, qos=1)
        await gcs.publish(Topics.vehicle(7, "cmd"), Command(id="ok", kind="hold").encode(), qos=1)
        async with asyncio.timeout(10):
            async for msg in gcs.messages:
                if str(msg.topic).endswith("/ack"):
                    ack = json.loads(bytes(msg.payload))  # type: ignore[arg-type]
                    break
    assert ack["id"] == "ok"
    assert ack["ok"] is True
    assert agent.kinds() == ["Hold"]  # the good command, and nothing from the bad ones
