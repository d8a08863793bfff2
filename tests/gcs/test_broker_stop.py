"""EmbeddedBroker.stop is bounded even when amqtt's shutdown hangs and swallows
cancellations (amqtt 0.12 does both while a client is still connected)."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest

from gcs.broker import EmbeddedBroker
from tests.support.timing import slow


class _HangingBroker:
    """A shutdown that never ends by itself and ignores its first ``swallow`` cancellations."""

    def __init__(self, swallow: int) -> None:
        self.swallow = swallow
        self.cancels = 0
        self.finished = False

    async def shutdown(self) -> None:
        while True:
            try:
                await asyncio.sleep(3600)
            except asyncio.CancelledError:
                self.cancels += 1
                if self.cancels > self.swallow:
                    self.finished = True
                    raise


@pytest.mark.parametrize("swallow", [0, 3])
async def test_stop_returns_when_shutdown_hangs_and_swallows_cancellation(
    swallow: int, caplog: Any
) -> None:
    b = EmbeddedBroker(port=1)
    fake = _HangingBroker(swallow)
    b._broker = fake  # type: ignore[assignment]
    t = time.perf_counter()
    await asyncio.wait_for(b.stop(timeout_s=0.5), slow(5))
    assert time.perf_counter() - t < 2.0
    assert fake.finished
    assert fake.cancels == swallow + 1
    assert "did not stop" in caplog.text
    await b.stop()  # stopped: nothing to do


async def test_stop_of_a_real_broker_with_a_client_connected() -> None:
    async with EmbeddedBroker(port=0) as b:
        _, writer = await asyncio.open_connection("127.0.0.1", b.port)
        writer.write(b"\x10\x0d\x00\x04MQTT\x04\x02\x00\x0a\x00\x01c")  # CONNECT, stays open
        await writer.drain()
        await asyncio.sleep(0.1)
    writer.close()


async def test_the_port_is_free_once_stop_returns_even_when_shutdown_hangs() -> None:
    """amqtt closes its listener last, after the sessions' clean-up where it hangs: the
    port stayed held, and a GCS restarted at once found its broker port taken."""
    from gcs.broker import bind_error

    b = EmbeddedBroker(port=0)
    await b.start()
    _, writer = await asyncio.open_connection("127.0.0.1", b.port)
    writer.write(b"\x10\x0d\x00\x04MQTT\x04\x02\x00\x0a\x00\x01c")  # CONNECT, stays open
    await writer.drain()
    await asyncio.sleep(0.1)

    async def hang(client_id: str) -> None:
        await asyncio.sleep(3600)

    assert b._broker is not None
    b._broker._cleanup_session = hang  # type: ignore[method-assign]
    await asyncio.wait_for(b.stop(timeout_s=0.3), slow(5))
    assert bind_error("127.0.0.1", b.port) is None
    writer.close()
