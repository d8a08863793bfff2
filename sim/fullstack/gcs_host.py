"""The GCS in the orchestrator's process: its FastAPI app, lifespan and a REST client.

``stop()`` then ``start()`` is a GCS restart (same database, same broker port).
"""

from __future__ import annotations

import asyncio
import secrets
from contextlib import AbstractAsyncContextManager
from pathlib import Path
from typing import Any

import httpx

from gcs import BrokerUrl, Settings, create_app
from shared.credentials import FleetSecrets

__all__ = ["GcsHost"]


class GcsHost:
    def __init__(
        self, db: Path, broker: BrokerUrl, n: int = 0, fleet: FleetSecrets | None = None
    ) -> None:
        self.token = secrets.token_hex(16)
        # Acks from a large fleet's agents, many per process, take longer than 5 s.
        self.settings = Settings(
            db=db,
            mqtt=broker,
            token=self.token,
            ack_timeout_s=max(5.0, 5.0 + n / 10.0),
            fleet=fleet,
        )
        self.client: httpx.AsyncClient | None = None
        self._life: AbstractAsyncContextManager[Any] | None = None
        self.starts = 0

    async def start(self, port_wait_s: float = 10.0) -> None:
        mqtt = self.settings.mqtt
        if mqtt.embedded and self.starts:
            # A restart: an embedded broker that took long to stop (a loaded machine) may
            # hold its port a moment longer; wait for it rather than fail the run.
            from gcs.broker import port_taken

            loop = asyncio.get_running_loop()
            end = loop.time() + port_wait_s
            while port_taken(mqtt.host, mqtt.port) and loop.time() < end:  # noqa: ASYNC110
                await asyncio.sleep(0.1)  # polls a port: no event to wait on
        app = create_app(self.settings)
        life = app.router.lifespan_context(app)
        await life.__aenter__()
        self._life = life
        self.client = httpx.AsyncClient(
            transport=httpx.ASGITransport(app=app),
            base_url="http://gcs/api/v1",
            headers={"Authorization": f"Bearer {self.token}"},
            timeout=30.0,
        )
        self.starts += 1

    async def stop(self) -> None:
        client, life = self.client, self._life
        self.client = self._life = None
        if client is not None:
            await client.aclose()
        if life is not None:
            await life.__aexit__(None, None, None)

    @property
    def http(self) -> httpx.AsyncClient:
        assert self.client is not None, "the GCS is not running"
        return self.client
