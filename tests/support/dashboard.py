"""The browser tests' rig: a real uvicorn GCS (own broker) and headless Chromium on it.

Chromium is Debian's ``/usr/bin/chromium`` (``SKYFORM_CHROMIUM`` names another binary) driven
by Playwright (never ``playwright install``); without either, :func:`launch_browser` skips
the calling test and says why.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import os
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import pytest
import uvicorn

from gcs.app import create_app
from gcs.broker import free_port
from gcs.settings import Settings
from tests.support.brokers import any_broker_for, running
from tests.support.gcs import AUTH, TOKEN, settings_for
from tests.support.timing import slow

__all__ = [
    "OUT",
    "LiveGcs",
    "launch_browser",
    "live_gcs",
    "open_dashboard",
    "pixel",
    "stats",
    "upload_and_load",
    "wait_online",
    "wait_stats",
]

CHROMIUM = Path(os.environ.get("SKYFORM_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
OUT = Path(__file__).resolve().parents[2] / "out" / "dashboard"

if TYPE_CHECKING:  # at run time only the browser fixture imports Playwright (it may be absent)
    from playwright.async_api import Browser, ConsoleMessage, Error, Page


def skip_without_browser() -> None:
    """Skip the calling test when Chromium or Playwright is missing."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} absent (apt-get install chromium chromium-driver)")
    if importlib.util.find_spec("playwright") is None:
        pytest.skip("playwright not installed (pip install -e '.[test]')")


@dataclass
class LiveGcs:
    base: str
    mqtt_port: int
    app: Any
    http: httpx.AsyncClient
    server: uvicorn.Server
    """set ``server.should_exit = True`` to take the GCS away under an open page"""
    console: list[tuple[str, str]] = field(default_factory=list)
    """(type, text) of every console message and uncaught page error"""

    def page_url(self) -> str:
        return f"{self.base}/?token={TOKEN}"

    def errors(self) -> list[str]:
        return [text for kind, text in self.console if kind == "error"]


@contextlib.asynccontextmanager
async def live_gcs(tmp_path: Path, **kw: Any) -> AsyncIterator[LiveGcs]:
    """A GCS served by uvicorn on a free TCP port, on its own broker; ``kw``: settings."""
    kw.setdefault("stale_s", Settings.stale_s)
    async with running(any_broker_for(tmp_path)) as broker:
        http_port = free_port()
        settings = settings_for(broker.port, tmp_path / "gcs.sqlite", **kw)
        app = create_app(settings)
        config = uvicorn.Config(app, port=http_port, log_level="warning", lifespan="on")
        server = uvicorn.Server(config)
        task = asyncio.create_task(server.serve())
        base = f"http://127.0.0.1:{http_port}"
        try:
            async with asyncio.timeout(slow(10)):
                while not server.started:  # noqa: ASYNC110 (uvicorn exposes a flag only)
                    await asyncio.sleep(0.02)
                await app.state.gcs.link.connected.wait()
            api = f"{base}/api/v1"
            async with httpx.AsyncClient(base_url=api, headers=AUTH, timeout=slow(20)) as c:
                yield LiveGcs(base, broker.port, app, c, server)
        finally:
            server.should_exit = True
            await asyncio.wait_for(task, slow(15))


async def wait_online(gcs: LiveGcs, n: int, timeout_s: float = 10.0) -> None:
    """Until ``n`` vehicles are online at the GCS (the automatic assignment needs every
    vehicle seen)."""
    async with asyncio.timeout(slow(timeout_s)):
        while sum(v["online"] for v in (await gcs.http.get("/fleet")).json()) < n:  # noqa: ASYNC110
            await asyncio.sleep(0.05)


async def upload_and_load(gcs: LiveGcs, show: Path, n: int) -> tuple[str, dict[str, Any]]:
    """Upload ``show``, wait for ``n`` vehicles, load it automatically, every vehicle
    acknowledging: (show id, the load's answer)."""
    data = await asyncio.to_thread(show.read_bytes)
    r = await gcs.http.post(f"/shows?filename={show.name}", content=data)
    assert r.status_code == 201, r.text
    show_id = r.json()["id"]
    await wait_online(gcs, n)
    r = await gcs.http.post(f"/shows/{show_id}/load", json={})
    assert "delivery" in r.json(), r.text
    assert r.json()["delivery"]["complete"], r.text
    load: dict[str, Any] = r.json()
    return show_id, load


@contextlib.asynccontextmanager
async def launch_browser() -> AsyncIterator[Browser]:
    """Headless Chromium through Playwright; skips the calling test without either."""
    skip_without_browser()
    from playwright.async_api import async_playwright

    async with async_playwright() as pw:
        b = await pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            await b.close()


async def open_dashboard(
    browser: Browser, gcs: LiveGcs, width: int = 1600, url: str | None = None, **kw: Any
) -> Page:
    """A page on the dashboard (``url``: another address on it; ``kw``: ``new_page``
    options such as ``timezone_id``)."""
    page = await browser.new_page(viewport={"width": width, "height": 1000}, **kw)

    def on_console(m: ConsoleMessage) -> None:
        gcs.console.append((m.type, m.text))

    def on_error(e: Error) -> None:
        gcs.console.append(("error", f"page error: {e}"))

    page.on("console", on_console)
    page.on("pageerror", on_error)
    await page.goto(url or gcs.page_url())
    await page.wait_for_function("() => window.skyformDashboard !== undefined")
    return page


async def stats(page: Page) -> dict[str, Any]:
    s: dict[str, Any] = await page.evaluate("() => window.skyformDashboard.stats()")
    return s


async def wait_stats(page: Page, js_condition: str, timeout_ms: int = 10_000) -> dict[str, Any]:
    """Wait until ``js_condition`` (an expression over ``s`` = stats()) holds (``timeout_ms``
    scaled by SKYFORM_TEST_SLOWDOWN)."""
    await page.wait_for_function(
        f"() => {{ const s = window.skyformDashboard.stats(); return {js_condition}; }}",
        timeout=slow(timeout_ms),
    )
    return await stats(page)


async def pixel(page: Page, canvas: str, x: float, y: float) -> list[int]:
    """The RGB of the canvas pixel under CSS point (x, y)."""
    rgb: list[int] = await page.evaluate(
        """([id, x, y]) => {
            const cv = document.getElementById(id);
            const k = cv.width / cv.clientWidth;
            const ctx = cv.getContext('2d');
            const d = ctx.getImageData(Math.floor(x * k), Math.floor(y * k), 1, 1).data;
            return [d[0], d[1], d[2]];
        }""",
        [canvas, x, y],
    )
    return rgb
