"""A GCS for the tests: its settings, the app behind an in-process httpx client, its fleet."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import httpx

from gcs.app import create_app
from gcs.settings import BrokerUrl, Settings
from tests.support.timing import slow

__all__ = ["AUTH", "TOKEN", "gcs_client", "settings_for", "wait_fleet"]

TOKEN = "test-token-123456"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def settings_for(port: int, db: Path, **kw: Any) -> Settings:
    """A GCS on the broker at 127.0.0.1:``port`` with its database at ``db``: short ack
    deadlines (4 s, scaled by SKYFORM_TEST_SLOWDOWN), re-sends (0.3 s) and staleness (2 s)
    for quick tests."""
    base = Settings(
        db=db,
        mqtt=BrokerUrl(port=port, embedded=False),
        token=TOKEN,
        ack_timeout_s=slow(4.0),
        retry_s=0.3,
        stale_s=2.0,
        client_id=f"gcs-{db.parent.name}",
    )
    return replace(base, **kw)


@contextlib.asynccontextmanager
async def gcs_client(settings: Settings) -> AsyncIterator[httpx.AsyncClient]:
    """The app through its lifespan, an authorised client on ``/api/v1``, its broker link up."""
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(
            transport=transport, base_url="http://gcs/api/v1", headers=AUTH, timeout=slow(20)
        ) as client:
            await asyncio.wait_for(app.state.gcs.link.connected.wait(), slow(10))
            yield client


async def wait_fleet(
    client: Any, n: int, pred: Callable[[dict[str, Any]], bool], timeout_s: float = 10.0
) -> None:
    """Until ``GET /fleet`` lists ``n`` vehicles for which ``pred(row)`` holds."""
    async with asyncio.timeout(slow(timeout_s)):
        while True:
            fleet = (await client.get("/fleet")).json()
            if len([v for v in fleet if pred(v)]) >= n:
                return
            await asyncio.sleep(0.05)
