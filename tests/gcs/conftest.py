"""Fixtures: a broker per test (own Mosquitto, else embedded amqtt), a GCS app via httpx
(:mod:`tests.support.gcs`)."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest

from tests.support.brokers import KINDS, Embedded, Mosquitto, any_broker_for, running
from tests.support.gcs import gcs_client, settings_for


@pytest.fixture(params=KINDS)
async def broker(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[Any]:
    b = Mosquitto(tmp_path) if request.param == "mosquitto" else Embedded()
    async with running(b):
        yield b


@pytest.fixture
async def any_broker(tmp_path: Path) -> AsyncIterator[Any]:
    """Mosquitto when installed, else the embedded broker (for tests that need just one)."""
    async with running(any_broker_for(tmp_path)) as b:
        yield b


@pytest.fixture
def make_gcs(tmp_path: Path) -> Callable[..., Any]:
    def make(port: int, **kw: Any) -> Any:
        return gcs_client(settings_for(port, tmp_path / "gcs.sqlite", **kw))

    return make
