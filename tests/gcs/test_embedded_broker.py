"""The embedded broker (amqtt 0.12.1 as ``skyform gcs`` runs it by default) on a client's
reconnect: each session gets the retained messages of its own subscriptions only, and
clients reconnecting together all get theirs. Real broker, real aiomqtt clients."""

from __future__ import annotations

import asyncio

import aiomqtt
import pytest

from gcs.broker import EmbeddedBroker
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.broker, pytest.mark.timeout(60)]


async def _retained(port: int, ident: str, wait_s: float = 1.0) -> list[str]:
    """Reconnect persistent session ``ident`` and collect what it is handed for
    ``wait_s``, subscribing to nothing new."""
    got: list[str] = []
    async with aiomqtt.Client("127.0.0.1", port, identifier=ident, clean_session=False) as c:
        try:
            async with asyncio.timeout(slow(wait_s)):
                async for m in c.messages:
                    got.append(f"{m.topic}={bytes(m.payload).decode()}")  # type: ignore[arg-type]
        except TimeoutError:
            pass
    return got


async def _subscribe_once(port: int, ident: str, topic: str) -> None:
    async with aiomqtt.Client("127.0.0.1", port, identifier=ident, clean_session=False) as c:
        await c.subscribe(topic, qos=1)
        async with asyncio.timeout(slow(5)):
            async for _ in c.messages:  # its retained message: subscribed and served
                break


async def test_a_reconnecting_session_gets_only_its_own_retained_messages() -> None:
    """amqtt offered a reconnecting session the retained messages of every filter any
    client had subscribed to: an agent was handed every vehicle's assignment."""
    async with EmbeddedBroker(port=0) as b:
        async with aiomqtt.Client("127.0.0.1", b.port, identifier="gcs") as pub:
            for v in (1, 2, 3):
                await pub.publish(f"t/vehicle/{v}/assign", f"plan-{v}", qos=1, retain=True)
        for v in (1, 2, 3):
            await _subscribe_once(b.port, f"agent-{v}", f"t/vehicle/{v}/assign")
        got = await _retained(b.port, "agent-1")
    assert got == ["t/vehicle/1/assign=plan-1"]


async def test_sessions_reconnecting_together_each_get_their_retained_messages() -> None:
    """Twenty agents reconnect at once, each subscribing to a new topic as it comes back
    (as an agent does for a show after its assignment): amqtt walked its subscription
    table across awaits and one connect died of 'dictionary changed size during
    iteration'."""
    n = 20
    async with EmbeddedBroker(port=0) as b:
        async with aiomqtt.Client("127.0.0.1", b.port, identifier="gcs") as pub:
            for v in range(n):
                await pub.publish(f"t/v/{v}/a", f"a{v}", qos=1, retain=True)
                await pub.publish(f"t/v/{v}/b", f"b{v}", qos=1, retain=True)
        for v in range(n):
            await _subscribe_once(b.port, f"ag-{v}", f"t/v/{v}/a")

        async def back(v: int) -> set[str]:
            got: set[str] = set()
            async with aiomqtt.Client(
                "127.0.0.1", b.port, identifier=f"ag-{v}", clean_session=False
            ) as c:
                await c.subscribe(f"t/v/{v}/b", qos=1)
                async with asyncio.timeout(slow(10)):
                    async for m in c.messages:
                        got.add(bytes(m.payload).decode())  # type: ignore[arg-type]
                        if got >= {f"a{v}", f"b{v}"}:
                            break
            return got

        results = await asyncio.gather(*(back(v) for v in range(n)))
    for v, got in enumerate(results):
        assert got == {f"a{v}", f"b{v}"}, (v, got)
