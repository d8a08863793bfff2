"""The broker in a process of its own (the benchmark's CPU split; the CLI embeds it in the GCS).

in ``{"config": {"port": P, "users": {name: hash}}}`` (``users`` optional: the fleet's
logins) → out ``{"port": {"port": P, "cpu_s": s}}``;
in ``{"stop": true}`` → ``{"stopped": {"cpu_s"}}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time

from gcs.broker import EmbeddedBroker
from sim.fullstack.stdio import emit, lines


async def main() -> None:
    logging.getLogger("amqtt").setLevel(logging.ERROR)
    inbox = lines()
    c = (await anext(inbox))["config"]
    async with EmbeddedBroker("127.0.0.1", int(c.get("port", 0)), c.get("users")) as broker:
        emit({"port": {"port": broker.port, "cpu_s": time.process_time()}})
        async for msg in inbox:
            if "stop" in msg:
                break
        emit({"stopped": {"cpu_s": time.process_time()}})


if __name__ == "__main__":
    with contextlib.suppress(StopAsyncIteration):  # stdin closed before the config
        asyncio.run(main())
