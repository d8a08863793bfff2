"""Fixtures: a broker per test (own Mosquitto, else embedded amqtt), a GCS app via httpx."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import httpx
import pytest

from gcs.app import create_app
from gcs.settings import BrokerUrl, Settings
from tests.gcs.brokers import MOSQUITTO, Embedded, Mosquitto
from tests.timing import slow

TOKEN = "test-token-123456"
AUTH = {"Authorization": f"Bearer {TOKEN}"}

KINDS = ["mosquitto", "amqtt"]


def _params() -> list[Any]:
    return [
        pytest.param(
            "mosquitto",
            marks=pytest.mark.skipif(MOSQUITTO is None, reason="no mosquitto binary"),
        ),
        "amqtt",
    ]


@pytest.fixture(params=_params())
async def broker(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[Any]:
    b: Mosquitto | Embedded = Mosquitto(tmp_path) if request.param == "mosquitto" else Embedded()
    await b.start()
    try:
        yield b
    finally:
        await b.stop()


@pytest.fixture
async def any_broker(tmp_path: Path) -> AsyncIterator[Any]:
    """Mosquitto when installed, else the embedded broker (for tests that need just one)."""
    b: Mosquitto | Embedded = Mosquitto(tmp_path) if MOSQUITTO else Embedded()
    await b.start()
    try:
        yield b
    finally:
        await b.stop()


def settings_for(port: int, db: Path, **kw: Any) -> Settings:
    base = Settings(
        db=db,
        mqtt=BrokerUrl(port=port, embedded=False),
        token=TOKEN,
        ack_timeout_s=4.0,
        retry_s=0.3,
        stale_s=2.0,
        client_id=f"gcs-{db.parent.name}",
    )
    return replace(base, **kw)


@contextlib.asynccontextmanager
async def gcs_client(settings: Settings) -> AsyncIterator[httpx.AsyncClient]:
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(
            transport=transport, base_url="http://gcs/api/v1", headers=AUTH, timeout=20
        ) as client:
            await asyncio.wait_for(app.state.gcs.link.connected.wait(), slow(10))
            yield client


@pytest.fixture
def make_gcs(tmp_path: Path) -> Callable[..., Any]:
    def make(port: int, **kw: Any) -> Any:
        return gcs_client(settings_for(port, tmp_path / "gcs.sqlite", **kw))

    return make
