"""A real uvicorn on an OS port with the embedded broker: HTTP and the telemetry socket."""

from __future__ import annotations

import asyncio
import base64
import json
import logging
from pathlib import Path

import httpx
import pytest
import uvicorn
import websockets
from websockets.typing import Subprotocol

from gcs.app import create_app
from gcs.broker import free_port
from gcs.settings import BrokerUrl, Settings
from tests.support.agents import SimAgent, running_agents
from tests.support.gcs import AUTH, TOKEN
from tests.support.timing import slow

# The waits below are bounded one by one (30 s start-up: the GCS's start-up collection
# walks the whole heap of a long pytest process; 30 s shutdown), so a stall fails with
# where it stalled instead of running into pytest's timeout.
pytestmark = [pytest.mark.broker, pytest.mark.network, pytest.mark.timeout(120)]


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
        async with asyncio.timeout(slow(30)):
            while not server.started:  # noqa: ASYNC110 (uvicorn exposes a flag only)
                await asyncio.sleep(0.02)
        agent = SimAgent(5, (1.0, 2.0, 0.0))
        async with running_agents([agent], mqtt_port):
            url = f"ws://127.0.0.1:{http_port}/api/v1/telemetry"
            with pytest.raises(websockets.InvalidStatus):
                async with websockets.connect(url):
                    pass
            # never in the URL (access logs print it): ?token= does not open the socket
            with pytest.raises(websockets.InvalidStatus):
                async with websockets.connect(f"{url}?token={TOKEN}"):
                    pass
            # the browser's way: the token as a base64url subprotocol beside skyform.v1,
            # which is the only one the GCS answers with
            b64 = base64.urlsafe_b64encode(TOKEN.encode()).decode().rstrip("=")
            protos = [Subprotocol("skyform.v1"), Subprotocol(f"bearer.{b64}")]
            async with websockets.connect(url, subprotocols=protos) as ws:
                assert ws.subprotocol == "skyform.v1"
                assert json.loads(await ws.recv()) is not None
            async with websockets.connect(url, additional_headers=AUTH) as ws:
                async with asyncio.timeout(slow(10)):
                    while True:
                        fleet = json.loads(await ws.recv())
                        if fleet and fleet[0]["pos"] == [1.0, 2.0, 0.0]:
                            break
            async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{http_port}") as c:
                r = await c.get("/api/v1/fleet/5", headers=AUTH, timeout=slow(5))
                assert r.json()["battery"] == 0.95
                assert (await c.get("/docs", timeout=slow(5))).status_code == 200
    finally:
        # not wait_for: it waits for a cancelled task to finish, however long that takes
        server.should_exit = True
        done, _ = await asyncio.wait({task}, timeout=slow(20))
        if not done:
            server.force_exit = True  # stop waiting for connections and background tasks
            done, _ = await asyncio.wait({task}, timeout=slow(10))
        stack = task.get_stack(limit=3)
        assert done, f"uvicorn did not stop in {slow(30):g} s; it waits in {stack}"
        task.result()


def test_uvicorn_logs_hide_the_token_in_query_strings() -> None:
    """``skyform gcs`` logs every request at info: ``GET /?token=…`` (the dashboard's
    URL) and a socket's URL were printed in full."""
    from gcs.cli import server_config

    server_config(object(), "127.0.0.1", free_port())
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    access, error = logging.getLogger("uvicorn.access"), logging.getLogger("uvicorn.error")
    for lg in (access, error):
        lg.addHandler(Keep())
    try:
        access.info(
            '%s - "%s %s HTTP/%s" %d', "1.2.3.4:5", "GET", f"/?x=1&token={TOKEN}", "1.1", 200
        )
        error.info(
            '%s - "WebSocket %s" [accepted]', "1.2.3.4:5", f"/api/v1/telemetry?token={TOKEN}"
        )
    finally:
        for lg in (access, error):
            lg.handlers = [h for h in lg.handlers if not isinstance(h, Keep)]
    assert len(lines) == 2
    assert all(TOKEN not in line and "token=[redacted]" in line for line in lines), lines
    assert "/?x=1&" in lines[0]
