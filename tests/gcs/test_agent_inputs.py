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
from tests.support.agents import SimAgent, running_agents
from tests.support.timing import slow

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
        async with asyncio.timeout(slow(10)):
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
        async with asyncio.timeout(slow(10)):
            async for msg in gcs.messages:
                if str(msg.topic).endswith("/ack"):
                    ack = json.loads(bytes(msg.payload))  # type: ignore[arg-type]
                    break
    assert ack["id"] == "ok"
    assert ack["ok"] is True
    assert agent.kinds() == ["Hold"]  # the good command, and nothing from the bad ones


async def _acks(gcs: aiomqtt.Client, want: int) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    async with asyncio.timeout(slow(10)):
        async for msg in gcs.messages:
            if str(msg.topic).endswith("/ack"):
                out.append(json.loads(bytes(msg.payload)))  # type: ignore[arg-type]
                if len(out) == want:
                    break
    return out


async def test_a_start_of_another_show_is_refused_and_a_repeat_assignment_loads_once(
    any_broker: Any,
) -> None:
    """(1) A start names its show: the agent refuses one for a show it has not loaded
    (a GCS whose load every vehicle refused believed the new show loaded). (2) The same
    plan under a new ack id is answered 'already loaded', and the retained show that
    follows it no longer queues a second load."""
    import time

    from shared.fleet_protocol import ShowBlob

    agent = SimAgent(7, (0.0, 0.0, 0.0))
    blob = ShowBlob(show_id="s1", sha256=SHA, show={"format": "skyform-show/1"})
    async with (
        running_agents([agent], any_broker.port),
        aiomqtt.Client("127.0.0.1", any_broker.port) as gcs,
    ):
        await gcs.subscribe(Topics.vehicle(7, "ack"))
        await gcs.publish(Topics.show("s1"), blob.encode(), qos=1, retain=True)
        await gcs.publish(Topics.vehicle(7, "assign"), _assign(), qos=1, retain=True)
        (loaded,) = await _acks(gcs, 1)
        assert (loaded["id"], loaded["ok"]) == ("a1", True)
        at = time.time() + 60
        other = Command(id="st-other", kind="start", show_id="s2", at_utc=at)
        mine = Command(id="st-mine", kind="start", show_id="s1", at_utc=at)
        await gcs.publish(Topics.vehicle(7, "cmd"), other.encode(), qos=1)
        await gcs.publish(Topics.vehicle(7, "cmd"), mine.encode(), qos=1)
        refused, started = await _acks(gcs, 2)
        assert (refused["id"], refused["ok"]) == ("st-other", False)
        assert refused["detail"] == "start of show s2, loaded: s1"
        assert (started["id"], started["ok"]) == ("st-mine", True)
        # the same plan again under a new id, then its show re-published (a GCS restart)
        await gcs.publish(Topics.vehicle(7, "assign"), _assign(id="a2"), qos=1, retain=True)
        (again,) = await _acks(gcs, 1)
        assert (again["id"], again["ok"], again["detail"]) == ("a2", True, "already loaded")
        await gcs.publish(Topics.show("s1"), blob.encode(), qos=1, retain=True)
        await asyncio.sleep(1.0)
    assert agent.kinds() == ["LoadShow", "StartAt"], agent.kinds()
