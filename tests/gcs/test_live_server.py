"""A real uvicorn on an OS port with the embedded broker: HTTP and the telemetry socket."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx
import pytest
import uvicorn
import websockets

from gcs.app import create_app
from gcs.broker import free_port
from gcs.settings import BrokerUrl, Settings
from tests.gcs.agents import SimAgent, running_agents
from tests.gcs.conftest import AUTH, TOKEN

pytestmark = [pytest.mark.broker, pytest.mark.network, pytest.mark.timeout(60)]


async def test_uvicorn_embedded_broker_and_websocket(tmp_path: Path) -> None:
    mqtt_port, http_port = free_port(), free_port()
    settings = Settings(
        db=tmp_path / "live.sqlite", mqtt=BrokerUrl(port=mqtt_port, embedded=True), token=TOKEN
    )
    server = uvicorn.Server(
        uvicorn.Config(create_app(settings), port=http_port, log_level="warning", lifespan="on")
    )
    task = asyncio.create_task(server.serve())
    try:
        async with asyncio.timeout(10):
            while not server.started:  # noqa: ASYNC110 (uvicorn exposes a flag only)
                await asyncio.sleep(0.02)
        agent = SimAgent(5, (1.0, 2.0, 0.0))
        async with running_agents([agent], mqtt_port):
            url = f"ws://127.0.0.1:{http_port}/api/v1/telemetry"
            with pytest.raises(websockets.InvalidStatus):
                async with websockets.connect(url):
                    pass
            async with websockets.connect(f"{url}?token={TOKEN}") as ws:
                async with asyncio.timeout(10):
                    while True:
                        fleet = json.loads(await ws.recv())
                        if fleet and fleet[0]["pos"] == [1.0, 2.0, 0.0]:
                            break
            async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{http_port}") as c:
                r = await c.get("/api/v1/fleet/5", headers=AUTH, timeout=5)
                assert r.json()["battery"] == 0.95
                assert (await c.get("/docs", timeout=5)).status_code == 200
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 15)
